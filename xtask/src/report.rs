//! Reports: a paper's section (tables of the paper's numbers beside ours, figures, claims), its
//! `report.md` and `results.json` (schema in docs/results.md), and the one report over all papers.
//!
//! The paper's numbers come from `assets/papers/<paper>.toml` ([`PaperNumbers`]), ours from the
//! stages' outputs; report code holds neither.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use serde::{Deserialize, Serialize};

use crate::pipeline::{RunHeader, RunView, read_done};
use crate::run_dir::RunDir;
use crate::stats::{MeanStat, Proportion};

/// `results.json`'s schema name; readers reject others.
pub(crate) const RESULTS_SCHEMA: &str = "excavo.results/1";

/// A number the paper states, from its data file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PaperValue {
    /// The value, when it is a number.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) value: Option<f64>,
    /// Its spread (± std), when the paper gives one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) std: Option<f64>,
    /// How the paper states it.
    pub(crate) text: String,
    /// Where (section, table, figure).
    pub(crate) source: String,
}

/// `assets/papers/<paper>.toml`: the paper's numbers by key.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PaperNumbers {
    /// The paper's citation.
    pub(crate) citation: String,
    /// Its numbers.
    pub(crate) values: BTreeMap<String, PaperValue>,
}

impl PaperNumbers {
    /// Parses a paper's data file.
    pub(crate) fn parse(text: &str, name: &str) -> anyhow::Result<Self> {
        toml::from_str(text).with_context(|| format!("parsing assets/papers/{name}.toml"))
    }

    /// The value stored under `key` (an error names a key the file lacks).
    pub(crate) fn get(&self, key: &str) -> anyhow::Result<PaperValue> {
        self.values.get(key).cloned().ok_or_else(|| anyhow!("assets/papers: no value `{key}`"))
    }
}

/// One of our numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub(crate) enum Ours {
    /// A single measured or counted value.
    Value {
        /// The value.
        value: f64,
    },
    /// A mean over trials.
    Mean(MeanStat),
    /// A proportion of trials.
    Proportion(Proportion),
    /// An estimate over `n` trials that is not a mean of per-trial values (a ratio of sums),
    /// with its bootstrap 95 % interval.
    Estimate {
        /// The estimate.
        value: f64,
        /// Trials.
        n: u64,
        /// Bootstrap 95 % interval.
        ci95: [f64; 2],
    },
    /// Not a number.
    Text {
        /// The text.
        text: String,
    },
}

/// One table row: a quantity, the paper's number (if it gives one) and ours.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Row {
    /// What is measured.
    pub(crate) quantity: String,
    /// Its unit (may be empty).
    pub(crate) unit: String,
    /// The paper's number.
    pub(crate) paper: Option<PaperValue>,
    /// Ours.
    pub(crate) ours: Ours,
}

impl Row {
    /// A row of `quantity` in `unit`.
    pub(crate) fn new(quantity: impl Into<String>, unit: &str, ours: Ours) -> Self {
        Self { quantity: quantity.into(), unit: unit.to_string(), paper: None, ours }
    }

    /// With the paper's number beside ours.
    pub(crate) fn paper(mut self, value: PaperValue) -> Self {
        self.paper = Some(value);
        self
    }
}

/// A claim of the paper (or of ours) checked by the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Claim {
    /// What is claimed.
    pub(crate) claim: String,
    /// Holds, does not hold, or cannot be decided here.
    pub(crate) holds: Option<bool>,
    /// The numbers that decide it.
    pub(crate) evidence: String,
}

/// A part of a section.
#[derive(Clone, Debug)]
enum Block {
    Heading(String),
    Text(String),
    Table { caption: String, rows: Vec<Row> },
    Figure { path: String, caption: String },
    Claim(Claim),
}

/// A paper's part of a report.
#[derive(Clone, Debug, Default)]
pub(crate) struct Section {
    blocks: Vec<Block>,
    tables: BTreeMap<String, Vec<Row>>,
    figures: Vec<String>,
    claims: Vec<Claim>,
}

impl Section {
    /// A `###` heading.
    pub(crate) fn heading(&mut self, text: impl Into<String>) {
        self.blocks.push(Block::Heading(text.into()));
    }

    /// A paragraph.
    pub(crate) fn text(&mut self, text: impl Into<String>) {
        self.blocks.push(Block::Text(text.into()));
    }

    /// The paper's citation, as a paragraph.
    pub(crate) fn cite(&mut self, numbers: &PaperNumbers) {
        self.blocks.push(Block::Text(format!("Paper: {}.", numbers.citation)));
    }

    /// A table `name` (its key in results.json) with a caption.
    pub(crate) fn table(&mut self, name: &str, caption: impl Into<String>, rows: Vec<Row>) {
        self.tables.insert(name.to_string(), rows.clone());
        self.blocks.push(Block::Table { caption: caption.into(), rows });
    }

    /// A figure, by its path relative to the run folder (the PNG; the SVG lies beside it).
    pub(crate) fn figure(&mut self, path: impl Into<String>, caption: impl Into<String>) {
        let path = path.into();
        self.figures.push(path.clone());
        self.figures.push(path.replace(".png", ".svg"));
        self.blocks.push(Block::Figure { path, caption: caption.into() });
    }

    /// A claim and whether it holds here.
    pub(crate) fn claim(&mut self, claim: &str, holds: Option<bool>, evidence: impl Into<String>) {
        let c = Claim { claim: claim.to_string(), holds, evidence: evidence.into() };
        self.claims.push(c.clone());
        self.blocks.push(Block::Claim(c));
    }

    /// The section as Markdown, figure paths prefixed by `prefix` (`""` or `egli-m545/`).
    fn markdown(&self, prefix: &str) -> String {
        let mut out = String::new();
        for block in &self.blocks {
            match block {
                Block::Heading(h) => {
                    let _ = writeln!(out, "### {h}\n");
                }
                Block::Text(t) => {
                    let _ = writeln!(out, "{t}\n");
                }
                Block::Table { caption, rows } => {
                    let _ = writeln!(out, "{caption}\n");
                    out.push_str("| quantity | paper | ours | n | 95 % interval |\n");
                    out.push_str("| --- | --- | --- | --- | --- |\n");
                    for row in rows {
                        let _ = writeln!(out, "{}", render_row(row));
                    }
                    out.push('\n');
                }
                Block::Figure { path, caption } => {
                    let _ = writeln!(out, "![{caption}]({prefix}{path})\n\n*{caption}*\n");
                }
                Block::Claim(c) => {
                    let verdict = match c.holds {
                        Some(true) => "holds",
                        Some(false) => "does not hold",
                        None => "not decided here",
                    };
                    let _ = writeln!(out, "- **{}** — {verdict}: {}\n", c.claim, c.evidence);
                }
            }
        }
        out
    }

    /// The section as a `results.json` paper object.
    fn results(&self, paper: &str, header: &RunHeader) -> serde_json::Value {
        serde_json::json!({
            "schema": RESULTS_SCHEMA,
            "paper": paper,
            "profile": header.profile,
            "commit": header.commit,
            "tables": self.tables,
            "figures": self.figures,
            "claims": self.claims,
        })
    }
}

/// A number with a precision that suits its size.
pub(crate) fn fmt_num(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.3e}")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

/// A single value: whole numbers (counts) as integers, the rest as [`fmt_num`].
pub(crate) fn fmt_value(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e6 { format!("{v:.0}") } else { fmt_num(v) }
}

fn render_row(row: &Row) -> String {
    let unit = if row.unit.is_empty() { String::new() } else { format!(" {}", row.unit) };
    let paper = match &row.paper {
        Some(p) => format!("{} ({})", p.text, p.source),
        None => "—".into(),
    };
    let (ours, n, ci) = match &row.ours {
        Ours::Value { value } => (format!("{}{unit}", fmt_value(*value)), "".into(), "".into()),
        Ours::Mean(s) => (
            format!("{} ± {}{unit}", fmt_num(s.mean), fmt_num(s.std)),
            s.n.to_string(),
            format!("[{}, {}]", fmt_num(s.ci95[0]), fmt_num(s.ci95[1])),
        ),
        Ours::Proportion(p) => (
            format!("{:.1} % ({}/{})", 100.0 * p.p, p.k, p.n),
            p.n.to_string(),
            format!("[{:.1}, {:.1}] %", 100.0 * p.ci95[0], 100.0 * p.ci95[1]),
        ),
        Ours::Estimate { value, n, ci95 } => (
            format!("{}{unit}", fmt_num(*value)),
            n.to_string(),
            format!("[{}, {}]", fmt_num(ci95[0]), fmt_num(ci95[1])),
        ),
        Ours::Text { text } => (text.clone(), "".into(), "".into()),
    };
    format!("| {} | {paper} | {ours} | {n} | {ci} |", row.quantity)
}

/// The timing table of a run: every stage's `done.json`.
fn timing<C>(view: &RunView<'_, C>) -> anyhow::Result<String> {
    let mut out = String::from(
        "| stage | wall | CPU | peak memory | counts |\n| --- | --- | --- | --- | --- |\n",
    );
    // Folders are numbered in pipeline order; the map is by name.
    let mut dirs: Vec<&PathBuf> = view.stage_dirs.values().collect();
    dirs.sort();
    for dir in dirs {
        if let Some(done) = read_done(dir)? {
            let counts: Vec<String> =
                done.counts.iter().map(|(k, v)| format!("{k} {}", fmt_value(*v))).collect();
            let _ = writeln!(
                out,
                "| {} | {:.1} s | {:.1} s | {} | {} |",
                done.stage,
                done.wall_s,
                done.cpu_s,
                done.peak_rss_mb.map_or("—".into(), |m| format!("{m:.0} MB")),
                counts.join(", ")
            );
        }
    }
    let _ = writeln!(out, "\nMachine: {}.", crate::machine::description());
    Ok(out)
}

/// A rendered paper: what `all` gathers.
#[derive(Clone, Debug)]
pub(crate) struct Rendered {
    /// The paper's name.
    pub(crate) paper: String,
    /// `# title` and everything below it, figure paths relative to the paper's folder.
    pub(crate) section: Section,
    /// Its title.
    pub(crate) title: String,
    /// Its timing table.
    pub(crate) timing: String,
    /// Its results object.
    pub(crate) results: serde_json::Value,
}

/// Writes a paper's `report.md` and `results.json` into its run folder.
pub(crate) fn write_paper<C>(
    run: &RunDir,
    paper: &str,
    title: &str,
    header: &RunHeader,
    section: &Section,
    view: &RunView<'_, C>,
) -> anyhow::Result<Rendered> {
    let timing = timing(view)?;
    let results = section.results(paper, header);
    let mut md = format!("# {title}\n\n");
    let _ = writeln!(
        md,
        "excavo reproduction, {}, commit `{}`{}. Every number of ours is read from this run's \
         stage outputs (`stages/*/summary.json`); the paper's come from `assets/papers/{paper}.toml`. \
         The resolved config is `config.toml`; the same numbers are in `results.json`.\n",
        match &header.config_file {
            Some(file) => format!("config `{file}` (in place of a profile)"),
            None => format!("profile `{}`", header.profile.name()),
        },
        header.commit,
        if header.dirty { " (with uncommitted changes)" } else { "" },
    );
    md.push_str(&section.markdown(""));
    md.push_str("### Timing\n\n");
    md.push_str(&timing);
    run.write("report.md", md.as_bytes())?;
    run.write("results.json", serde_json::to_string_pretty(&results)?.as_bytes())?;
    Ok(Rendered {
        paper: paper.to_string(),
        section: section.clone(),
        title: title.to_string(),
        timing,
        results,
    })
}

/// Writes the report over all papers into `root` (each paper's section with its figures under
/// `<paper>/`).
pub(crate) fn write_all(
    run: &RunDir,
    profile: &str,
    commit: &str,
    papers: &[Rendered],
) -> anyhow::Result<()> {
    let mut md = format!(
        "# excavo: the three papers reproduced\n\nProfile `{profile}`, commit `{commit}`. Each \
         paper's run folder (`<paper>/`) holds its config, stage outputs, figures and its own \
         report.\n\n"
    );
    for p in papers {
        let _ = writeln!(md, "## {}\n", p.title);
        md.push_str(&p.section.markdown(&format!("{}/", p.paper)));
        md.push_str("### Timing\n\n");
        md.push_str(&p.timing);
        md.push('\n');
    }
    run.write("report.md", md.as_bytes())?;
    let results = serde_json::json!({
        "schema": RESULTS_SCHEMA,
        "profile": profile,
        "commit": commit,
        "papers": papers.iter().map(|p| p.results.clone()).collect::<Vec<_>>(),
    });
    run.write("results.json", serde_json::to_string_pretty(&results)?.as_bytes())?;
    Ok(())
}

/// Reads a `results.json`, rejecting an unknown schema.
pub(crate) fn read_results(path: &Path) -> anyhow::Result<serde_json::Value> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let value: serde_json::Value =
        serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))?;
    match value["schema"].as_str() {
        Some(RESULTS_SCHEMA) => Ok(value),
        other => Err(anyhow!("{}: unknown results schema {other:?}", path.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats;

    #[test]
    fn rows_render_the_paper_beside_ours_with_n_and_interval() {
        let paper = PaperValue {
            value: Some(3.8),
            std: Some(1.47),
            text: "3.80 ± 1.47".into(),
            source: "Sec. VI".into(),
        };
        let row = Row::new(
            "efficiency",
            "cm³/W",
            Ours::Mean(stats::mean_stat(&[1.0, 2.0, 3.0]).unwrap()),
        )
        .paper(paper);
        assert_eq!(
            render_row(&row),
            "| efficiency | 3.80 ± 1.47 (Sec. VI) | 2.00 ± 1.00 cm³/W | 3 | [-0.484, 4.48] |"
        );
        let row = Row::new("jams", "", Ours::Proportion(stats::proportion(1, 4)));
        assert!(
            render_row(&row).contains("25.0 % (1/4) | 4 | [4.6, 69.9] %"),
            "{}",
            render_row(&row)
        );
        assert_eq!(fmt_value(720_000.0), "720000");
        assert_eq!(fmt_value(7_200_000.0), "7.200e6");
        assert_eq!(fmt_value(3.0), "3");
        assert_eq!(fmt_num(3.0), "3.00");
        assert_eq!(fmt_num(0.0414), "0.041");
    }

    #[test]
    fn paper_numbers_parse_and_missing_keys_are_errors() {
        let text =
            "citation = \"X\"\n[values.\"a.b\"]\nvalue = 2.0\ntext = \"2\"\nsource = \"Sec. 1\"\n";
        let numbers = PaperNumbers::parse(text, "x").unwrap();
        assert_eq!(numbers.get("a.b").unwrap().value, Some(2.0));
        assert!(numbers.get("a.c").is_err());
        assert!(PaperNumbers::parse("citation = \"X\"\nbogus = 1\n", "x").is_err());
    }
}
