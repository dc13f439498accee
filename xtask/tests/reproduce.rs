//! `cargo xtask reproduce-paper` through the binary, as a user runs it: all three papers' smoke
//! profiles into one folder, resumed without rerunning anything; killed (SIGKILL) at several
//! points and resumed to the same results; sharded over two processes and merged to the same
//! results; and bad input of every kind answered with an error, never a panic or a silent rerun.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn xtask() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_xtask"));
    c.env("RUST_LOG", "warn");
    c
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("excavo-xtask-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run(args: &[&str]) -> Output {
    xtask().args(args).output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "xtask {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The error of a failing command (exit status 1 or 2, no panic).
fn fails(args: &[&str]) -> String {
    let out = run(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "xtask {args:?} should fail");
    assert!(matches!(out.status.code(), Some(1 | 2)), "{args:?}: {:?}\n{stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{args:?} panicked:\n{stderr}");
    stderr
}

/// The one run folder directly under `runs`.
fn only_folder(runs: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(runs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs[0].clone()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn all_papers_smoke_writes_every_output_and_a_resumed_run_skips_every_stage() {
    let runs = temp("all");
    ok(&["reproduce-paper", "all", "--profile", "smoke", "--runs", s(&runs)]);
    let root = only_folder(&runs);
    let report = read(&root.join("report.md"));
    for title in ["## egli-m545", "## zhu-rocks", "## cloud-rassor"] {
        assert!(report.contains(title), "{title} missing from the report");
    }
    assert!(
        report.contains("seed 0: deployed the network of step"),
        "cloud-rassor's smoke profile selects a checkpoint and the report says which"
    );
    let results: serde_json::Value =
        serde_json::from_str(&read(&root.join("results.json"))).unwrap();
    assert_eq!(results["schema"], "excavo.results/1");
    assert_eq!(results["papers"].as_array().unwrap().len(), 3);
    for paper in ["egli-m545", "zhu-rocks", "cloud-rassor"] {
        let dir = root.join(paper);
        let config = read(&dir.join("config.toml"));
        assert!(
            config.contains("[run]") && config.contains("commit = ") && config.contains("[config")
        );
        for stage in std::fs::read_dir(dir.join("stages")).unwrap() {
            let stage = stage.unwrap().path();
            let done: serde_json::Value =
                serde_json::from_str(&read(&stage.join("done.json"))).unwrap();
            assert!(done["wall_s"].as_f64().unwrap() >= 0.0 && done["hash"].is_string());
        }
        for figure in results["papers"].as_array().unwrap().iter().filter(|p| p["paper"] == paper) {
            for f in figure["figures"].as_array().unwrap() {
                assert!(dir.join(f.as_str().unwrap()).exists(), "{paper}: {f} missing");
            }
        }
        let log = read(&dir.join("logs/run.jsonl"));
        assert!(log.lines().all(|l| serde_json::from_str::<serde_json::Value>(l).is_ok()));
        assert!(log.contains("stage done"));
    }
    let again = ok(&["reproduce-paper", "--run", s(&root)]);
    assert!(!again.contains("stages run"), "a resumed finished run reran stages:\n{again}");
    assert_eq!(again.matches("stages already done").count(), 3, "{again}");
    assert_eq!(read(&root.join("results.json")), serde_json::to_string_pretty(&results).unwrap());
    std::fs::remove_dir_all(&runs).unwrap();
}

/// Waits (at most 60 s) until `path` exists or the child exits.
fn wait_for(child: &mut std::process::Child, path: &Path) {
    let start = Instant::now();
    while !path.exists() && start.elapsed() < Duration::from_secs(60) {
        if child.try_wait().unwrap().is_some() {
            return;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn a_run_killed_at_several_points_resumes_to_the_uninterrupted_results() {
    let runs = temp("kill");
    let whole = runs.join("whole");
    ok(&["reproduce-paper", "all", "--profile", "smoke", "--runs", s(&whole)]);
    let expected = read(&only_folder(&whole).join("results.json"));

    let killed = runs.join("killed");
    // Kill points: as a stage starts, and after a stage is done but before the report.
    let points = [
        "egli-m545/stages/01-collect/started.json",
        "zhu-rocks/stages/01-collect/started.json",
        "zhu-rocks/stages/01-collect/done.json",
    ];
    let mut root: Option<PathBuf> = None;
    let mut interrupted_mid_stage = false;
    for point in points {
        let mut cmd = xtask();
        match &root {
            None => {
                cmd.args(["reproduce-paper", "all", "--profile", "smoke", "--runs", s(&killed)])
            }
            Some(r) => cmd.args(["reproduce-paper", "--run", s(r)]),
        };
        let mut child = cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
        if root.is_none() {
            let start = Instant::now();
            while (!killed.exists() || std::fs::read_dir(&killed).unwrap().next().is_none())
                && start.elapsed() < Duration::from_secs(60)
            {
                std::thread::sleep(Duration::from_millis(1));
            }
            root = Some(only_folder(&killed));
        }
        let r = root.clone().unwrap();
        wait_for(&mut child, &r.join(point));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let zhu = r.join("zhu-rocks/stages/01-collect");
        interrupted_mid_stage |=
            zhu.join("started.json").exists() && !zhu.join("done.json").exists();
    }
    assert!(interrupted_mid_stage, "one kill landed inside the rock collection");
    let r = root.unwrap();
    ok(&["reproduce-paper", "--run", s(&r)]);
    assert_eq!(read(&r.join("results.json")), expected);
    for paper in ["egli-m545", "zhu-rocks", "cloud-rassor"] {
        assert_eq!(
            read(&r.join(paper).join("results.json")),
            read(&only_folder(&whole).join(paper).join("results.json")),
            "{paper}"
        );
    }
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn two_shards_in_two_processes_merge_into_the_unsharded_run() {
    let runs = temp("shards");
    let whole = runs.join("whole");
    ok(&["reproduce-paper", "zhu-rocks", "--profile", "smoke", "--runs", s(&whole)]);
    let whole = only_folder(&whole);
    let shards = runs.join("shards");
    let spawn = |spec: &str| {
        xtask()
            .args([
                "reproduce-paper",
                "zhu-rocks",
                "--profile",
                "smoke",
                "--runs",
                s(&shards),
                "--shard",
                spec,
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn("0/2"), spawn("1/2"));
    for child in [a, b] {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let mut parts: Vec<PathBuf> =
        std::fs::read_dir(&shards).unwrap().map(|e| e.unwrap().path()).collect();
    parts.sort();
    assert_eq!(parts.len(), 2);
    assert!(!parts[0].join("report.md").exists(), "a shard stops after its stage");
    let resumed = ok(&["reproduce-paper", "--run", s(&parts[0])]);
    assert!(
        resumed.contains("already done: 01-collect") && !resumed.contains("report"),
        "{resumed}"
    );
    assert!(!parts[0].join("report.md").exists(), "a finished shard waits for the merge");
    let merged = runs.join("merged");
    ok(&["merge-runs", s(&parts[0]), s(&parts[1]), "--into", s(&merged)]);
    let out = ok(&["reproduce-paper", "--run", s(&merged)]);
    assert!(out.contains("stages already done: 01-collect"), "{out}");
    assert_eq!(read(&merged.join("results.json")), read(&whole.join("results.json")));
    let stage = "stages/01-collect";
    assert_eq!(
        read(&merged.join(stage).join("summary.json")),
        read(&whole.join(stage).join("summary.json"))
    );
    assert!(
        std::fs::read(merged.join(stage).join("rocks.mcap")).unwrap()
            == std::fs::read(whole.join(stage).join("rocks.mcap")).unwrap(),
        "the merged log is the unsharded one"
    );
    // Merging shards that disagree.
    let other = runs.join("other");
    ok(&[
        "reproduce-paper",
        "zhu-rocks",
        "--profile",
        "smoke",
        "--runs",
        s(&other),
        "--shard",
        "1/2",
        "--seed",
        "9",
    ]);
    let other = only_folder(&other);
    let err = fails(&["merge-runs", s(&parts[0]), s(&other), "--into", s(&runs.join("bad"))]);
    assert!(err.contains("collect.seed"), "{err}");
    let err = fails(&["merge-runs", s(&parts[0]), "--into", s(&runs.join("bad"))]);
    assert!(err.contains("missing"), "{err}");
    let text = read(&parts[1].join("config.toml")).replacen("commit = \"", "commit = \"x", 1);
    std::fs::write(parts[1].join("config.toml"), text).unwrap();
    let err = fails(&["merge-runs", s(&parts[0]), s(&parts[1]), "--into", s(&runs.join("bad"))]);
    assert!(err.contains("commit"), "{err}");
    assert!(!runs.join("bad").exists(), "a refused merge writes nothing");
    std::fs::remove_dir_all(&runs).unwrap();
}

/// zhu-rocks' training shards in place: the stages before it once (`--until`), two shards
/// training their models side by side inside the run, and the run finished from their models
/// to the unsharded results.
#[test]
fn training_shards_in_place_and_the_run_finishes_from_their_models() {
    let runs = temp("in-place");
    let whole = runs.join("whole");
    ok(&["reproduce-paper", "zhu-rocks", "--profile", "smoke", "--runs", s(&whole)]);
    let whole = only_folder(&whole);
    let start = runs.join("run");
    let args = ["reproduce-paper", "zhu-rocks", "--profile", "smoke", "--runs", s(&start)];
    ok(&[&args[..], &["--until", "dataset"]].concat());
    let root = only_folder(&start);
    let err = fails(&["reproduce-paper", "--run", s(&root), "--shard", "0/2"]);
    assert!(err.contains("03-pretrain") && err.contains("in place"), "{err}");
    ok(&["reproduce-paper", "--run", s(&root), "--until", "pretrain"]);
    let spawn = |spec: &str| {
        xtask()
            .args(["reproduce-paper", "--run", s(&root), "--shard", spec])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn("0/2"), spawn("1/2"));
    for child in [a, b] {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let stage = root.join("stages/04-train-dynamics");
    assert!(!stage.join("done.json").exists(), "a shard does not finish the stage");
    assert!(!root.join("report.md").exists());
    let units: Vec<PathBuf> =
        std::fs::read_dir(stage.join("units")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(
        units.len(),
        11,
        "9 Table I rows (2 of them the RGB-D camera), 1 FF, the final model"
    );
    assert!(units.iter().all(|u| u.join("trained.json").exists()));
    let stamp = |u: &Path| std::fs::metadata(u.join("trained.json")).unwrap().modified().unwrap();
    let before: Vec<_> = units.iter().map(|u| stamp(u)).collect();
    let header = read(&root.join("config.toml"));
    assert!(!header.contains("shard"), "the run itself stays whole:\n{header}");
    ok(&["reproduce-paper", "--run", s(&root)]);
    let after: Vec<_> = units.iter().map(|u| stamp(u)).collect();
    assert_eq!(before, after, "finishing the stage trained nothing again");
    assert_eq!(read(&root.join("results.json")), read(&whole.join("results.json")));
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn bad_input_is_an_error_that_says_what_and_where() {
    let runs = temp("bad");
    let r = s(&runs);
    let err = fails(&["reproduce-paper", "rocks", "--runs", r]);
    assert!(err.contains("zhu-rocks") && err.contains("all"), "{err}");
    let err = fails(&["reproduce-paper", "egli-m545", "--profile", "huge", "--runs", r]);
    assert!(err.contains("smoke") && err.contains("full"), "{err}");
    let err = fails(&[
        "reproduce-paper",
        "egli-m545",
        "--profile",
        "smoke",
        "--set",
        "collect.sede=1",
        "--runs",
        r,
    ]);
    assert!(err.contains("collect.sede"), "{err}");
    let err = fails(&[
        "reproduce-paper",
        "egli-m545",
        "--profile",
        "smoke",
        "--set",
        "collect.seed=abc",
        "--runs",
        r,
    ]);
    assert!(err.contains("collect.seed"), "{err}");
    let err = fails(&[
        "reproduce-paper",
        "egli-m545",
        "--set",
        "collect.excitation.duration_s=1e9",
        "--runs",
        r,
    ]);
    assert!(err.contains("duration_s"), "{err}");
    let bad = runs.join("bad.toml");
    std::fs::write(&bad, "[collect]\nseed = 1\nsede = 2\n[collect.excitation]\n").unwrap();
    let err = fails(&["reproduce-paper", "egli-m545", "--config", s(&bad), "--runs", r]);
    assert!(err.contains("sede") && err.contains("bad.toml"), "{err}");
    for spec in ["3/2", "0/0", "x"] {
        let err = fails(&[
            "reproduce-paper",
            "zhu-rocks",
            "--profile",
            "smoke",
            "--shard",
            spec,
            "--runs",
            r,
        ]);
        assert!(err.contains("shard") || err.contains(spec), "{spec}: {err}");
    }
    let err = fails(&[
        "reproduce-paper",
        "egli-m545",
        "--profile",
        "smoke",
        "--shard",
        "0/2",
        "--runs",
        r,
    ]);
    assert!(err.contains("no shardable stage"), "{err}");
    // Configs that only the machine's geometry, the bin or the arm refuse, and counts that
    // would exhaust memory: refused by name before the run folder exists.
    for (paper, set, names) in [
        ("egli-m545", "collect.excitation.limit_margin=[2.0, 0.08, 0.08, 0.1]", "limit_margin"),
        ("egli-m545", "collect.excitation.duration_s=1e-9", "duration_s"),
        ("zhu-rocks", "collect.path.start_x=50.0", "start_x"),
        ("zhu-rocks", "collect.path.start_x=nan", "start_x"),
        ("zhu-rocks", "collect.world.home.x=5.0", "home"),
        ("zhu-rocks", "collect.world.bucket.teeth=1000000", "teeth"),
        ("cloud-rassor", "sim2d.terrain.octaves=0", "octaves"),
        ("egli-m545", "train_policy.trpo.log_std_init=nan", "log_std_init"),
    ] {
        let err =
            fails(&["reproduce-paper", paper, "--profile", "smoke", "--set", set, "--runs", r]);
        assert!(err.contains(names), "{set}: {err}");
    }
    assert_eq!(std::fs::read_dir(&runs).unwrap().count(), 1, "refused configs leave no run folder");
    let err = fails(&[
        "reproduce-paper",
        "egli-m545",
        "--profile",
        "smoke",
        "--runs",
        "/proc/version/runs",
    ]);
    assert!(err.contains("/proc/version/runs"), "{err}");

    // A finished run, then damage to it.
    ok(&["reproduce-paper", "egli-m545", "--profile", "smoke", "--runs", r]);
    let run_dir =
        std::fs::read_dir(&runs).unwrap().map(|e| e.unwrap().path()).find(|p| p.is_dir()).unwrap();
    let err = fails(&["reproduce-paper", "zhu-rocks", "--run", s(&run_dir)]);
    assert!(err.contains("egli-m545"), "{err}");
    let err = fails(&["reproduce-paper", "--run", s(&run_dir), "--profile", "full"]);
    assert!(err.contains("smoke"), "{err}");
    let done = run_dir.join("stages/01-collect/done.json");
    std::fs::write(&done, "{ not json").unwrap();
    let err = fails(&["reproduce-paper", "--run", s(&run_dir)]);
    assert!(err.contains("corrupt") && err.contains("done.json"), "{err}");
    assert_eq!(read(&done), "{ not json", "a corrupt done.json is never silently rerun over");
    std::fs::remove_file(&done).unwrap();
    let config = run_dir.join("config.toml");
    std::fs::write(&config, read(&config).replacen("format = 1", "format = 99", 1)).unwrap();
    let err = fails(&["reproduce-paper", "--run", s(&run_dir)]);
    assert!(err.contains("incompatible"), "{err}");
    let err = fails(&["reproduce-paper", "--run", s(&runs.join("nothing-here"))]);
    assert!(err.contains("nothing-here"), "{err}");
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn a_changed_config_reruns_its_stage_and_the_collect_command_stops_after_collection() {
    let runs = temp("rerun");
    ok(&["reproduce-paper", "cloud-rassor", "--profile", "smoke", "--runs", s(&runs.join("a"))]);
    let root = only_folder(&runs.join("a"));
    let out = ok(&["reproduce-paper", "--run", s(&root), "--set", "cycle_3d.duration_s=2.0"]);
    assert!(
        out.contains("stages run: 02-cycle-3d") && out.contains("already done: 01-cycle-2d"),
        "{out}"
    );
    assert!(read(&root.join("config.toml")).contains("duration_s = 2.0"));
    // The previous config's outputs are moved aside, not deleted.
    let kept = root.join("superseded/02-cycle-3d");
    assert!(kept.join("summary.json").exists() && kept.join("done.json").exists());
    let err =
        fails(&["collect", "--paper", "cloud-rassor", "--profile", "smoke", "--runs", s(&runs)]);
    assert!(err.contains("no stage `collect`"), "{err}");
    ok(&["collect", "--paper", "egli-m545", "--profile", "smoke", "--runs", s(&runs.join("b"))]);
    let root = only_folder(&runs.join("b"));
    assert!(root.join("stages/01-collect/done.json").exists() && !root.join("report.md").exists());
    let out = ok(&["reproduce-paper", "--run", s(&root)]);
    assert!(out.contains("already done: 01-collect") && out.contains("report"), "{out}");
    // More Dyna rounds continue from the finished one instead of starting over.
    let dyna = root.join("stages/05-dyna");
    let first = read(&dyna.join("round-1/round.json"));
    let out = ok(&["reproduce-paper", "--run", s(&root), "--set", "dyna.rounds=2"]);
    assert!(out.contains("stages run: 05-dyna"), "{out}");
    assert_eq!(read(&dyna.join("round-1/round.json")), first, "round 1 is kept as it was");
    assert!(dyna.join("round-2/round.json").exists() && !root.join("superseded").exists());
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn two_collections_started_together_get_two_complete_folders() {
    let runs = temp("concurrent");
    let spawn = || {
        xtask()
            .args([
                "collect",
                "--paper",
                "zhu-rocks",
                "--profile",
                "smoke",
                "--seed",
                "3",
                "--runs",
                s(&runs),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn(), spawn());
    for child in [a, b] {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let mut folders: Vec<PathBuf> =
        std::fs::read_dir(&runs).unwrap().map(|e| e.unwrap().path()).collect();
    folders.sort();
    assert_eq!(folders.len(), 2, "{folders:?}");
    let summary = |dir: &Path| read(&dir.join("stages/01-collect/summary.json"));
    assert_eq!(
        summary(&folders[0]),
        summary(&folders[1]),
        "same seed, same data, separate folders"
    );
    for dir in &folders {
        let log = std::fs::read(dir.join("stages/01-collect/rocks.mcap")).unwrap();
        let read = excavo_sim::rocks::read_log(&log).unwrap();
        assert!(read.damage.is_none(), "{}: {:?}", dir.display(), read.damage);
        assert_eq!(read.value.trajectories.len(), 6, "the smoke profile's six");
    }
    std::fs::remove_dir_all(&runs).unwrap();
}
