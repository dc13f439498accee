//! Run folders: `runs/<name>-<profile>-<timestamp>[-<n>]/`, the one place that knows their layout.
//!
//! A folder is created with `create_dir` (never `create_dir_all` on the final component), so two
//! runs started in the same second get different folders (`-2`, `-3`, ... on a collision), and
//! is locked for as long as a process works in it, so two processes never write one run.
//!
//! ```text
//! config.toml        the resolved config ([run]: paper, profile, commit, versions; [config])
//! stages/NN-name/    a stage's outputs, summary.json, and done.json (written last)
//! report.md          the paper's numbers beside ours
//! results.json       the same numbers, machine-readable (docs/results.md)
//! figures/           PNG + SVG
//! logs/run.jsonl     tracing events as JSON lines
//! ```

use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};

/// A run folder, locked by this process.
pub(crate) struct RunDir {
    /// The folder itself.
    pub(crate) root: PathBuf,
    /// Held for the folder's lifetime (released when dropped).
    _lock: File,
}

impl RunDir {
    /// Creates `<runs>/<name>-<profile>-<UTC timestamp>/` (with `-2`, `-3`, ... if another run
    /// took that name) and locks it. `name` and `profile` must be plain names.
    pub(crate) fn create(runs: &Path, name: &str, profile: &str) -> anyhow::Result<Self> {
        for part in [name, profile] {
            check_plain_name(part)?;
        }
        std::fs::create_dir_all(runs)
            .with_context(|| format!("creating the runs folder {}", runs.display()))?;
        let stem = format!("{name}-{profile}-{}", utc_timestamp());
        for attempt in 1..1000 {
            let root = if attempt == 1 {
                runs.join(&stem)
            } else {
                runs.join(format!("{stem}-{attempt}"))
            };
            match std::fs::create_dir(&root) {
                Ok(()) => return Self::open(&root),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => {
                    return Err(e).with_context(|| format!("creating {}", root.display()));
                }
            }
        }
        bail!("could not find a free run folder name for {stem} under {}", runs.display())
    }

    /// Opens and locks an existing run folder; another process holding it is an error. Temporary
    /// files a killed process left behind (the atomic writer's `.<name>.<6 letters>`) are
    /// reported and removed: with the lock held, no writer of this folder is alive.
    pub(crate) fn open(root: &Path) -> anyhow::Result<Self> {
        if !root.is_dir() {
            bail!("{} is not a run folder", root.display());
        }
        let lock_path = root.join(".lock");
        let lock = File::create(&lock_path)
            .with_context(|| format!("creating the lock {}", lock_path.display()))?;
        match lock.try_lock() {
            Ok(()) => {
                for stale in stale_temporaries(root)? {
                    tracing::warn!(file = %stale.display(), "removing a stale temporary file of an interrupted write");
                    std::fs::remove_file(&stale)
                        .with_context(|| format!("removing {}", stale.display()))?;
                }
                Ok(Self { root: root.to_path_buf(), _lock: lock })
            }
            Err(std::fs::TryLockError::WouldBlock) => {
                bail!("{} is in use by another process", root.display())
            }
            Err(std::fs::TryLockError::Error(e)) => {
                Err(e).with_context(|| format!("locking {}", root.display()))
            }
        }
    }

    /// Opens an existing run folder with a shared lock, for a shard working inside it beside
    /// other shards (each on its own units): it excludes a process holding the whole folder,
    /// not another shard, and leaves stale temporaries for the next exclusive opener.
    pub(crate) fn open_shared(root: &Path) -> anyhow::Result<Self> {
        if !root.is_dir() {
            bail!("{} is not a run folder", root.display());
        }
        let lock_path = root.join(".lock");
        let lock = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .with_context(|| format!("opening the lock {}", lock_path.display()))?;
        match lock.try_lock_shared() {
            Ok(()) => Ok(Self { root: root.to_path_buf(), _lock: lock }),
            Err(std::fs::TryLockError::WouldBlock) => {
                bail!("{} is in use by another process", root.display())
            }
            Err(std::fs::TryLockError::Error(e)) => {
                Err(e).with_context(|| format!("locking {}", root.display()))
            }
        }
    }

    /// A path below the folder, creating its parent folders.
    pub(crate) fn path(&self, relative: &str) -> anyhow::Result<PathBuf> {
        let path = self.root.join(relative);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        Ok(path)
    }

    /// Writes `relative` in the run folder atomically.
    pub(crate) fn write(&self, relative: &str, contents: &[u8]) -> anyhow::Result<PathBuf> {
        let path = self.path(relative)?;
        excavo_sim::stage::write_atomic(&path, contents)?;
        Ok(path)
    }
}

/// Every file below `root`, sorted, not descending into folders named in `skip`.
///
/// Symbolic links are never followed nor listed (a warning names each): what is listed is inside
/// `root`, so a caller that removes what it finds can never reach outside it.
pub(crate) fn files_below(root: &Path, skip: &[&str]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in
            std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))?
        {
            let entry = entry.with_context(|| format!("reading {}", dir.display()))?;
            let path = entry.path();
            // `DirEntry::file_type` is the entry's own type (lstat): a link is a link here.
            let kind = entry.file_type().with_context(|| format!("reading {}", path.display()))?;
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if kind.is_symlink() {
                tracing::warn!(link = %path.display(), "skipping a symbolic link: only the folder's own files are walked");
            } else if kind.is_dir() {
                if !skip.contains(&name) {
                    stack.push(path);
                }
            } else {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Files under `root` named as the atomic writer names its temporary files: `.<name>.<six
/// letters or digits>`.
pub(crate) fn stale_temporaries(root: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let temporary = |path: &PathBuf| {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        name.strip_prefix('.').and_then(|rest| rest.rsplit_once('.')).is_some_and(
            |(base, suffix)| {
                !base.is_empty()
                    && suffix.len() == 6
                    && suffix.chars().all(|c| c.is_ascii_alphanumeric())
            },
        )
    };
    Ok(files_below(root, &[])?.into_iter().filter(temporary).collect())
}

/// A name that is safe as one path component: letters, digits, `-`, `_`, `.`, not starting with
/// a dot.
pub(crate) fn check_plain_name(name: &str) -> anyhow::Result<()> {
    let ok = !name.is_empty()
        && !name.starts_with('.')
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if !ok {
        bail!("`{name}` is not a plain name (letters, digits, `-`, `_`, `.`; no path separators)");
    }
    Ok(())
}

/// `YYYYMMDD-HHMMSS` in UTC, from the system clock (civil-from-days, no time-zone database).
pub(crate) fn utc_timestamp() -> String {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let (h, m, s) = (rem / 3600, (rem % 3600) / 60, rem % 60);
    let (y, mo, d) = civil_from_days(days);
    format!("{y:04}{mo:02}{d:02}-{h:02}{m:02}{s:02}")
}

/// Howard Hinnant's days-to-civil conversion.
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(20_434), (2025, 12, 12));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
    }

    #[test]
    fn runs_in_the_same_second_get_their_own_folders_and_a_folder_has_one_owner() {
        let runs = std::env::temp_dir().join(format!("excavo-rundir-{}", std::process::id()));
        let a = RunDir::create(&runs, "p", "smoke").unwrap();
        let b = RunDir::create(&runs, "p", "smoke").unwrap();
        assert_ne!(a.root, b.root);
        let err = RunDir::open(&a.root).err().unwrap();
        assert!(format!("{err:#}").contains("in use"), "{err:#}");
        let root = a.root.clone();
        drop(a);
        assert!(RunDir::open(&root).is_ok(), "the lock goes with its holder");
        let shared = RunDir::open_shared(&root).unwrap();
        assert!(RunDir::open_shared(&root).is_ok(), "shards share a folder");
        assert!(RunDir::open(&root).is_err(), "a whole-run process waits for the shards");
        drop(shared);
        for bad in ["../x", "a/b", ".hidden", ""] {
            assert!(RunDir::create(&runs, "p", bad).is_err(), "{bad}");
        }
        // A killed writer's temporary file is reported and removed by the next owner; files that
        // only look alike stay.
        std::fs::create_dir_all(root.join("stages/01-x")).unwrap();
        std::fs::write(root.join("stages/01-x/.done.json.aB3xY9"), "half").unwrap();
        std::fs::write(root.join(".keep.json"), "mine").unwrap();
        std::fs::write(root.join(".lock.toolong7"), "mine").unwrap();
        assert_eq!(stale_temporaries(&root).unwrap(), [root.join("stages/01-x/.done.json.aB3xY9")]);
        drop(RunDir::open(&root).unwrap());
        assert!(stale_temporaries(&root).unwrap().is_empty());
        assert!(root.join(".keep.json").exists());
        std::fs::remove_dir_all(&runs).unwrap();
    }

    /// The reproduction of the probe's finding: a link inside the run folder to a folder outside
    /// it, holding a file named like a temporary. The sweep neither follows nor removes it.
    #[cfg(unix)]
    #[test]
    fn the_stale_temporary_sweep_never_follows_a_link_out_of_the_run_folder() {
        let base = std::env::temp_dir().join(format!("excavo-rundir-link-{}", std::process::id()));
        let outside = base.join("outside");
        std::fs::create_dir_all(&outside).unwrap();
        std::fs::write(outside.join(".notes.abcdef"), "not ours").unwrap();
        let run = RunDir::create(&base.join("runs"), "p", "smoke").unwrap();
        let root = run.root.clone();
        drop(run);
        std::fs::create_dir_all(root.join("stages")).unwrap();
        std::os::unix::fs::symlink(&outside, root.join("stages/linked")).unwrap();
        std::os::unix::fs::symlink(outside.join(".notes.abcdef"), root.join(".linked.abcdef"))
            .unwrap();
        assert!(stale_temporaries(&root).unwrap().is_empty());
        drop(RunDir::open(&root).unwrap());
        assert_eq!(std::fs::read_to_string(outside.join(".notes.abcdef")).unwrap(), "not ours");
        assert!(root.join(".linked.abcdef").symlink_metadata().is_ok(), "the link itself stays");
        std::fs::remove_dir_all(&base).unwrap();
    }
}
