//! The three papers' pipelines: per paper its config (the `[config]` of `config.toml`), its
//! stages (one library call each) and its report section.

pub(crate) mod cloud_rassor;
pub(crate) mod egli_m545;
pub(crate) mod zhu_rocks;

use crate::report::PaperNumbers;

/// The three reproduced papers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum PaperName {
    /// Zhu et al.: fragmented rocks, Franka + bucket.
    ZhuRocks,
    /// Egli & Hutter: the M545 hydraulic excavator.
    EgliM545,
    /// Cloud et al.: RASSOR lunar excavation.
    CloudRassor,
}

impl PaperName {
    /// All three, in the order `all` runs them (cheapest first).
    pub(crate) const ALL: [PaperName; 3] =
        [PaperName::EgliM545, PaperName::CloudRassor, PaperName::ZhuRocks];

    /// The name in folders and reports.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Self::ZhuRocks => "zhu-rocks",
            Self::EgliM545 => "egli-m545",
            Self::CloudRassor => "cloud-rassor",
        }
    }

    /// The paper of a run folder's `[run] paper`.
    pub(crate) fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// The paper's numbers (`assets/papers/<paper>.toml`, embedded).
pub(crate) fn numbers(paper: PaperName) -> anyhow::Result<PaperNumbers> {
    let text = match paper {
        PaperName::ZhuRocks => include_str!("../../assets/papers/zhu-rocks.toml"),
        PaperName::EgliM545 => include_str!("../../assets/papers/egli-m545.toml"),
        PaperName::CloudRassor => include_str!("../../assets/papers/cloud-rassor.toml"),
    };
    PaperNumbers::parse(text, paper.name())
}

/// The built-in profile texts of paper `$name` (`xtask/profiles/<name>/<profile>.toml`).
#[macro_export]
macro_rules! profiles {
    ($name:literal, $profile:expr) => {
        match $profile {
            $crate::profile::Profile::Smoke => {
                include_str!(concat!("../../profiles/", $name, "/smoke.toml"))
            }
            $crate::profile::Profile::Quick => {
                include_str!(concat!("../../profiles/", $name, "/quick.toml"))
            }
            $crate::profile::Profile::Full => {
                include_str!(concat!("../../profiles/", $name, "/full.toml"))
            }
        }
    };
}

/// Runs `f` with the paper's pipeline type.
#[macro_export]
macro_rules! with_paper {
    ($paper:expr, $p:ident => $body:expr) => {
        match $paper {
            $crate::papers::PaperName::ZhuRocks => {
                type $p = $crate::papers::zhu_rocks::ZhuRocks;
                $body
            }
            $crate::papers::PaperName::EgliM545 => {
                type $p = $crate::papers::egli_m545::EgliM545;
                $body
            }
            $crate::papers::PaperName::CloudRassor => {
                type $p = $crate::papers::cloud_rassor::CloudRassor;
                $body
            }
        }
    };
}
