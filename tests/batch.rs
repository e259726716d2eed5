//! `batch` and `report` end to end: shards as separate processes with the environment
//! the engines set, a killed shard re-run, baselines, bad input, the deploy examples.
//!
//! Every process started here is waited for with a time limit and killed when it runs
//! over. The limits are generous bounds (a debug build on a loaded 2-core machine), not
//! expectations: they only turn a hang into a failure.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant, SystemTime};

/// The longest any one process of these tests may run.
const PROCESS_LIMIT: Duration = Duration::from_secs(240);

/// Environment variables a shard reads; cleared in every child so the test's own
/// environment cannot choose its shard.
const SHARD_VARS: [&str; 6] = [
    "JOB_COMPLETION_INDEX",
    "STEREOSERVO_SHARD_COUNT",
    "SLURM_ARRAY_TASK_ID",
    "SLURM_ARRAY_TASK_MIN",
    "SLURM_ARRAY_TASK_COUNT",
    "SLURM_CPUS_PER_TASK",
];

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_stereoservo"));
    for v in SHARD_VARS {
        c.env_remove(v);
    }
    c
}

/// A finished process.
struct Ran {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

/// A started process whose output goes to files (no pipe to fill up).
struct Started {
    child: Child,
    out: PathBuf,
    err: PathBuf,
}

fn start(mut cmd: Command, logs: &Path, tag: &str) -> Started {
    std::fs::create_dir_all(logs).unwrap();
    let (out, err) = (logs.join(format!("{tag}.out")), logs.join(format!("{tag}.err")));
    cmd.stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap());
    Started {
        child: cmd.spawn().expect("spawn"),
        out,
        err,
    }
}

impl Started {
    /// Waits at most `limit`; kills the process and fails the test beyond it.
    fn wait(mut self, limit: Duration) -> Ran {
        let deadline = Instant::now() + limit;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!("process still running after {limit:?}: killed");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        Ran {
            code: status.code(),
            stdout: std::fs::read_to_string(&self.out).unwrap_or_default(),
            stderr: std::fs::read_to_string(&self.err).unwrap_or_default(),
        }
    }
}

fn run(cmd: Command, logs: &Path, tag: &str) -> Ran {
    start(cmd, logs, tag).wait(PROCESS_LIMIT)
}

/// Short rendered recordings of every scenario with four seeds (the seed drives the
/// renderer's noise: different frames), made once by the CLI:
/// `simulate --render --scenario S --seed K --max-steps 4 --record DIR` (40 frames each). The
/// flat-background fixture look keeps them small, except for `cluttered-jpeg`, whose
/// clutter and JPEG frames are the point.
fn rendered() -> &'static [(String, PathBuf)] {
    static RENDERED: OnceLock<(tempfile::TempDir, Vec<(String, PathBuf)>)> = OnceLock::new();
    &RENDERED
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let scenarios = ["paper", "second-rig", "distortion", "cluttered-jpeg"];
            let runs: Vec<(String, &str, u64)> = scenarios
                .iter()
                .flat_map(|s| (0..4u64).map(move |k| (format!("{s}-s{k}"), *s, k)))
                .collect();
            let mut recs = Vec::new();
            // Two at a time: the machine has two cores.
            for pair in runs.chunks(2) {
                let started: Vec<(String, PathBuf, Started)> = pair
                    .iter()
                    .map(|(name, s, k)| {
                        let rec = dir.path().join(format!("rec-{name}"));
                        let mut c = bin();
                        c.args(["simulate", "--render", "--scenario", s, "--seed", &k.to_string()])
                            .args(["--max-steps", "4", "--record"])
                            .arg(&rec);
                        if *s != "cluttered-jpeg" {
                            c.arg("--config").arg(root().join("fixtures/fixture.toml"));
                        }
                        (name.clone(), rec, start(c, &dir.path().join("logs"), name))
                    })
                    .collect();
                for (name, rec, p) in started {
                    let r = p.wait(PROCESS_LIMIT);
                    assert_eq!(r.code, Some(0), "simulate {name}: {}", r.stderr);
                    recs.push((format!("r-{name}"), rec));
                }
            }
            (dir, recs)
        })
        .1
}

fn fixture(name: &str) -> PathBuf {
    root().join("fixtures").join(name)
}

/// Writes a CSV manifest of (name, recording, config).
fn write_manifest(path: &Path, entries: &[(String, PathBuf, Option<PathBuf>)]) {
    let mut text = String::from("name,recording,config\n");
    for (n, r, c) in entries {
        let c = c.as_ref().map(|c| c.display().to_string()).unwrap_or_default();
        text += &format!("{n},{},{c}\n", r.display());
    }
    std::fs::write(path, text).unwrap();
}

/// The names a batch's stderr reports as done (`[k/n] NAME: done in …`), in order.
fn done_names(stderr: &str) -> Vec<String> {
    stderr
        .lines()
        .filter_map(|l| {
            let (name, rest) = l.split_once("] ")?.1.split_once(": ")?;
            rest.starts_with("done in ").then(|| name.to_string())
        })
        .collect()
}

fn summaries(out: &Path, names: &[String]) -> BTreeMap<String, Vec<u8>> {
    names
        .iter()
        .map(|n| {
            let p = out.join(n).join("summary.json");
            (
                n.clone(),
                std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
            )
        })
        .collect()
}

/// The 22 runs of the sharding test, all distinct: the 3 fixtures with the pre-grasp goal
/// of the rendered runs and with the default configuration, and the 4 rendered scenarios
/// with 4 seeds each (with the pre-grasp goal).
fn regression_set() -> Vec<(String, PathBuf, Option<PathBuf>)> {
    let goal = Some(fixture("pre-grasp.toml"));
    let mut set = Vec::new();
    for f in ["paper", "distortion", "bad-input"] {
        set.push((format!("fx-{f}"), fixture(f), goal.clone()));
        set.push((format!("fx-{f}-default"), fixture(f), None));
    }
    for (n, r) in rendered() {
        set.push((n.clone(), r.clone(), goal.clone()));
    }
    set
}

#[test]
fn four_shard_processes_give_the_unsharded_results_each_recording_once() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let set = regression_set();
    assert!(set.len() >= 20);
    let names: Vec<String> = set.iter().map(|e| e.0.clone()).collect();
    let csv = dir.path().join("set.csv");
    write_manifest(&csv, &set);
    // The unsharded run reads the same set as JSON lines.
    let jsonl = dir.path().join("set.jsonl");
    let lines: Vec<String> = set
        .iter()
        .map(|(n, r, c)| {
            serde_json::json!({"name": n, "recording": r, "config": c.as_ref().map(|c| c.display().to_string())})
                .to_string()
        })
        .collect();
    std::fs::write(&jsonl, lines.join("\n") + "\n").unwrap();

    let reference = dir.path().join("reference");
    let mut c = bin();
    c.arg("batch")
        .arg(&jsonl)
        .arg("--out")
        .arg(&reference)
        .args(["--jobs", "2"]);
    let r = run(c, &logs, "reference");
    assert_eq!(r.code, Some(0), "{}", r.stderr);

    // Four shards at once, one recording at a time each: two as Kubernetes Indexed Job
    // pods, two as Slurm array tasks of `--array=1-4` through the sbatch script itself.
    let sharded = dir.path().join("sharded");
    let path_dir = dir.path().join("path");
    std::fs::create_dir_all(&path_dir).unwrap();
    std::os::unix::fs::symlink(env!("CARGO_BIN_EXE_stereoservo"), path_dir.join("stereoservo")).unwrap();
    let path = format!("{}:{}", path_dir.display(), std::env::var("PATH").unwrap_or_default());
    let mut procs = Vec::new();
    for (k, count_as) in [(0, "env"), (1, "flag")] {
        let mut c = bin();
        c.arg("batch")
            .arg(&csv)
            .arg("--out")
            .arg(&sharded)
            .args(["--jobs", "1"]);
        c.env("JOB_COMPLETION_INDEX", k.to_string());
        match count_as {
            "env" => c.env("STEREOSERVO_SHARD_COUNT", "4"),
            _ => c.args(["--shard-count", "4"]),
        };
        procs.push(start(c, &logs, &format!("k8s-{k}")));
    }
    for task in [3, 4] {
        let mut c = Command::new("bash");
        c.arg(root().join("deploy/slurm/batch.sbatch")).arg(&csv).arg(&sharded);
        for v in SHARD_VARS {
            c.env_remove(v);
        }
        c.env("PATH", &path)
            .env("SLURM_ARRAY_TASK_ID", task.to_string())
            .env("SLURM_ARRAY_TASK_MIN", "1")
            .env("SLURM_ARRAY_TASK_COUNT", "4")
            .env("SLURM_CPUS_PER_TASK", "1");
        procs.push(start(c, &logs, &format!("slurm-{task}")));
    }
    let mut done = Vec::new();
    for (k, p) in procs.into_iter().enumerate() {
        let r = p.wait(PROCESS_LIMIT);
        assert_eq!(r.code, Some(0), "shard process {k}: {}", r.stderr);
        // Shard k of 4 takes entries k, k+4, …: with 21 entries, 6 for shard 0, else 5.
        let expected = names.iter().enumerate().filter(|(i, _)| i % 4 == k).count();
        let head = format!("shard {k}/4: {expected} recordings, {expected} done, 0 skipped, 0 failed");
        assert!(r.stdout.contains(&head), "process {k}: {}", r.stdout);
        done.extend(done_names(&r.stderr));
    }
    done.sort();
    let mut all = names.clone();
    all.sort();
    assert_eq!(done, all, "every recording done exactly once across the shards");
    for k in 0..4 {
        assert!(sharded.join(format!(".shard-{k}-of-4.json")).is_file());
    }
    assert!(
        summaries(&sharded, &names) == summaries(&reference, &names),
        "sharded summaries differ from the unsharded run's"
    );

    // An unchanged re-run passes against its baseline.
    let mut c = bin();
    c.arg("report").arg(&sharded).arg("--baseline").arg(&reference);
    let r = run(c, &logs, "report");
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stdout.contains("0 regressed") && r.stdout.contains(&format!("{} recordings, 0 failed", set.len())),
        "{}",
        r.stdout
    );
}

fn mtimes(out: &Path, names: &[String]) -> BTreeMap<String, SystemTime> {
    names
        .iter()
        .filter_map(|n| {
            let m = std::fs::metadata(out.join(n).join("summary.json")).ok()?;
            Some((n.clone(), m.modified().ok()?))
        })
        .collect()
}

#[test]
fn a_killed_shard_rerun_completes_without_redoing_finished_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let set: Vec<(String, PathBuf, Option<PathBuf>)> =
        ["paper", "distortion", "bad-input", "paper", "distortion", "bad-input"]
            .iter()
            .enumerate()
            .map(|(i, f)| (format!("rec{i}-{f}"), fixture(f), None))
            .collect();
    let names: Vec<String> = set.iter().map(|e| e.0.clone()).collect();
    let manifest = dir.path().join("m.csv");
    write_manifest(&manifest, &set);
    let out = dir.path().join("out");
    let batch = || {
        let mut c = bin();
        c.arg("batch")
            .arg(&manifest)
            .arg("--out")
            .arg(&out)
            .args(["--jobs", "1", "--shard", "0/1"]);
        c
    };
    let mut p = start(batch(), &logs, "first");
    let deadline = Instant::now() + PROCESS_LIMIT;
    while mtimes(&out, &names).is_empty() {
        assert!(Instant::now() < deadline, "no summary within {PROCESS_LIMIT:?}");
        assert!(
            p.child.try_wait().unwrap().is_none(),
            "the shard ended before any summary"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    p.child.kill().unwrap();
    let killed = p.wait(Duration::from_secs(30));
    assert_eq!(killed.code, None, "killed by a signal");
    let before = mtimes(&out, &names);
    assert!(
        !before.is_empty() && before.len() < names.len(),
        "killed mid-run: {} of {} done",
        before.len(),
        names.len()
    );

    let r = run(batch(), &logs, "rerun");
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let after = mtimes(&out, &names);
    assert_eq!(after.len(), names.len(), "the re-run completes the set");
    for (n, t) in &before {
        assert_eq!(after.get(n), Some(t), "{n} was redone");
        assert!(r.stderr.contains(&format!("{n}: skipped")), "{}", r.stderr);
    }
    for n in &names {
        for f in std::fs::read_dir(out.join(n)).unwrap() {
            let f = f.unwrap().file_name();
            assert!(!f.to_string_lossy().contains(".tmp-"), "{n}: leftover {f:?}");
        }
    }
    let mut redone = done_names(&r.stderr);
    redone.sort();
    let mut missing: Vec<String> = names.iter().filter(|n| !before.contains_key(*n)).cloned().collect();
    missing.sort();
    assert_eq!(redone, missing, "exactly the unfinished recordings are done");
}

#[test]
fn report_against_a_baseline_flags_a_degraded_config_and_passes_the_same_one() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    // The end-effector mark's minimum value raised from 40 to 210: the shaded mark is
    // lost on 80 of fixtures/paper's 120 frames, and on bad-input only the mark's lit cap
    // is segmented, so its calibration at the last station is off (p moved by ≈ 2 % with
    // the former soft-edge unmixing) or, with the later unmixing of the edge pixels, not valid at all
    // ("the motion so far could not calibrate the rig", as on paper's 40 frames): either
    // is a regression.
    let degraded = dir.path().join("degraded.toml");
    let goal = std::fs::read_to_string(fixture("pre-grasp.toml")).unwrap();
    std::fs::write(&degraded, goal + "\n[vision.end_effector]\nmin_value = 210\n").unwrap();
    let entries = |cfg: &Path| -> Vec<(String, PathBuf, Option<PathBuf>)> {
        ["paper", "bad-input"]
            .iter()
            .map(|f| (f.to_string(), fixture(f), Some(cfg.to_path_buf())))
            .collect()
    };
    let batch = |tag: &str, cfg: &Path| {
        let manifest = dir.path().join(format!("{tag}.csv"));
        write_manifest(&manifest, &entries(cfg));
        let out = dir.path().join(tag);
        let mut c = bin();
        c.arg("batch").arg(&manifest).arg("--out").arg(&out);
        let r = run(c, &logs, tag);
        assert_eq!(r.code, Some(0), "{tag}: {}", r.stderr);
        out
    };
    let base = batch("base", &fixture("pre-grasp.toml"));
    let worse = batch("worse", &degraded);
    let report = |dir_: &Path, tag: &str| {
        let (json, md) = (
            dir.path().join(format!("{tag}.json")),
            dir.path().join(format!("{tag}.md")),
        );
        let mut c = bin();
        c.arg("report")
            .arg(dir_)
            .arg("--baseline")
            .arg(&base)
            .arg("--json")
            .arg(&json)
            .arg("--markdown")
            .arg(&md);
        let r = run(c, &logs, tag);
        let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(std::fs::read_to_string(&md).unwrap().trim(), r.stdout.trim());
        (r, json)
    };
    let (same, json) = report(&base, "same");
    assert_eq!(same.code, Some(0), "{}", same.stderr);
    assert_eq!(json["regressions"], 0);

    let (r, json) = report(&worse, "worse");
    assert_eq!(r.code, Some(1), "{}\n{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("2 of 2 recordings regressed"), "{}", r.stderr);
    let verdicts = json["verdicts"].as_array().unwrap();
    let reasons = |name: &str| -> String {
        let v = verdicts.iter().find(|v| v["name"] == name).unwrap();
        assert_eq!(v["verdict"], "regressed", "{v}");
        v["reasons"].to_string()
    };
    assert!(
        reasons("paper").contains("frames used 120 → 40"),
        "{}",
        reasons("paper")
    );
    let bad_input = reasons("bad-input");
    assert!(
        bad_input.contains("p moved") || bad_input.contains("calibration valid → not valid"),
        "{bad_input}"
    );
    let row = json["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["name"] == "paper")
        .unwrap();
    assert_eq!(row["frames_used"], 40);
    // The row carries the truth metrics; with 4 stations of the lit cap alone the
    // calibration, hence an r_pq median, may or may not come (it did with the former
    // soft-edge unmixing, 0.66 mm; it does not with the later unmixing).
    assert!(row["truth"]["r_pq_frames"].is_number(), "{row}");
    assert!(row["truth"]["final_true_error_mm"].is_number(), "{row}");
}

fn one_line_error(r: &Ran) -> String {
    let lines: Vec<&str> = r.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{}", r.stderr);
    lines[0].to_string()
}

/// (tag, manifest text, arguments, environment, what the error line names).
type BadCase = (
    &'static str,
    String,
    Vec<&'static str>,
    Vec<(&'static str, &'static str)>,
    &'static str,
);

#[test]
fn bad_manifests_and_shards_exit_2_with_one_line_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let good = format!("name,recording,config\na,{},\n", fixture("bad-input").display());
    let cases: Vec<BadCase> = vec![
        (
            "header",
            "name,path\na,b\n".into(),
            vec![],
            vec![],
            "name,recording,config",
        ),
        (
            "dup",
            "name,recording,config\na,r,\na,s,\n".into(),
            vec![],
            vec![],
            "used twice",
        ),
        (
            "unsafe",
            "name,recording,config\na/../x,r,\n".into(),
            vec![],
            vec![],
            "'/'",
        ),
        ("shard", good.clone(), vec!["--shard", "4/4"], vec![], "shard 4 of 4"),
        (
            "index",
            good.clone(),
            vec![],
            vec![("JOB_COMPLETION_INDEX", "x")],
            "JOB_COMPLETION_INDEX",
        ),
        (
            "nocount",
            good.clone(),
            vec![],
            vec![("JOB_COMPLETION_INDEX", "1")],
            "STEREOSERVO_SHARD_COUNT",
        ),
        (
            "countonly",
            good.clone(),
            vec!["--shard-count", "4"],
            vec![],
            "no shard index",
        ),
        (
            "slurm",
            good,
            vec![],
            vec![("SLURM_ARRAY_TASK_ID", "2"), ("SLURM_ARRAY_TASK_COUNT", "2")],
            "shard 2 of 2",
        ),
    ];
    for (tag, text, args, env, expect) in cases {
        let manifest = dir.path().join(format!("{tag}.csv"));
        std::fs::write(&manifest, text).unwrap();
        let out = dir.path().join(format!("out-{tag}"));
        let mut c = bin();
        c.arg("batch").arg(&manifest).arg("--out").arg(&out).args(args);
        for (k, v) in env {
            c.env(k, v);
        }
        let r = run(c, &logs, tag);
        assert_eq!(r.code, Some(2), "{tag}: {}", r.stderr);
        let line = one_line_error(&r);
        assert!(line.starts_with("error:") && line.contains(expect), "{tag}: {line}");
        assert!(!out.exists(), "{tag}: nothing written on a bad manifest");
    }
    let mut c = bin();
    c.args(["batch", "/nonexistent/m.csv", "--out"])
        .arg(dir.path().join("o"));
    let r = run(c, &logs, "missing");
    assert_eq!(r.code, Some(2));
    assert!(one_line_error(&r).contains("/nonexistent/m.csv"));
    let mut c = bin();
    c.arg("report").arg(dir.path().join("nothing-here"));
    let r = run(c, &logs, "report-missing");
    assert_eq!(r.code, Some(2), "{}", r.stderr);
}

#[test]
fn a_bad_recording_fails_alone_and_a_later_success_clears_its_error() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let manifest = dir.path().join("m.csv");
    let good = fixture("bad-input");
    let missing = dir.path().join("not-yet-recorded");
    write_manifest(
        &manifest,
        &[
            ("bad".into(), missing.clone(), None),
            ("good".into(), good.clone(), None),
        ],
    );
    let out = dir.path().join("out");
    let batch = || {
        let mut c = bin();
        c.arg("batch").arg(&manifest).arg("--out").arg(&out);
        c
    };
    let r = run(batch(), &logs, "first");
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(out.join("good/summary.json").is_file());
    let log = std::fs::read_to_string(out.join("good/run.log")).unwrap();
    assert!(log.contains("decode") && log.contains("pairs/s"), "{log}");
    let error = std::fs::read_to_string(out.join("bad/error.txt")).unwrap();
    assert_eq!(error.lines().count(), 1);
    assert!(error.contains("not-yet-recorded"), "{error}");
    let mut c = bin();
    c.arg("report").arg(&out);
    let r = run(c, &logs, "report");
    assert_eq!(r.code, Some(0));
    assert!(
        r.stdout.contains("| bad | failed: ") && r.stdout.contains("2 recordings, 1 failed"),
        "{}",
        r.stdout
    );

    // A batch summary is the `process --summary` of the same recording and config.
    let single = dir.path().join("single.json");
    let mut c = bin();
    c.arg("process").arg(&good).arg("--summary").arg(&single);
    assert_eq!(run(c, &logs, "process").code, Some(0));
    assert_eq!(
        std::fs::read(&single).unwrap(),
        std::fs::read(out.join("good/summary.json")).unwrap()
    );

    // The recording appears: the re-run does it, skips the other, and clears error.txt.
    std::os::unix::fs::symlink(&good, &missing).unwrap();
    let r = run(batch(), &logs, "second");
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains("1 done, 1 skipped, 0 failed"), "{}", r.stdout);
    assert!(!out.join("bad/error.txt").exists());
    assert_eq!(
        std::fs::read(out.join("bad/summary.json")).unwrap(),
        std::fs::read(out.join("good/summary.json")).unwrap()
    );
}

#[test]
fn the_deploy_examples_have_what_the_engines_need() {
    let yaml = std::fs::read_to_string(root().join("deploy/k8s/batch-job.yaml")).unwrap();
    assert!(!yaml.contains('\t'), "YAML indents with spaces only");
    let value = |key: &str| -> Vec<String> {
        yaml.lines()
            .filter_map(|l| {
                l.trim()
                    .strip_prefix(key)
                    .map(|v| v.trim().trim_matches('"').to_string())
            })
            .collect()
    };
    assert_eq!(value("kind:"), vec!["Job", "Job"], "the batch Job and the report Job");
    assert_eq!(value("completionMode:"), vec!["Indexed"]);
    let completions = value("completions:");
    assert_eq!(completions.len(), 1);
    let n = &completions[0];
    assert_eq!(&value("parallelism:")[0], n);
    let count_at = yaml
        .find("name: STEREOSERVO_SHARD_COUNT")
        .expect("the shard count is set");
    let count = yaml[count_at..]
        .lines()
        .nth(1)
        .and_then(|l| l.trim().strip_prefix("value:"))
        .unwrap();
    assert_eq!(
        count.trim().trim_matches('"'),
        n,
        "STEREOSERVO_SHARD_COUNT = completions"
    );
    assert!(
        yaml.contains(&format!(".shard-*-of-{n}.json")) && yaml.contains(&format!("-ge {n} ]")),
        "the report waits for {n} shard markers"
    );
    for needed in [
        "- batch",
        "- report",
        "--baseline",
        "volumeMounts:",
        "persistentVolumeClaim:",
        "restartPolicy: Never",
    ] {
        assert!(yaml.contains(needed), "{needed} missing");
    }

    let sbatch = root().join("deploy/slurm/batch.sbatch");
    let script = std::fs::read_to_string(&sbatch).unwrap();
    assert!(
        script.lines().any(|l| l.starts_with("#SBATCH --array=")),
        "the array line"
    );
    assert!(script.contains("--dependency=\"afterany:"), "the dependent report job");
    // From a login node, the script submits itself as the array, then the report.
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("sbatch.log");
    let fake = dir.path().join("sbatch");
    std::fs::write(
        &fake,
        format!("#!/bin/sh\nprintf '%s\\n' \"$*\" >> {}\necho 4242\n", log.display()),
    )
    .unwrap();
    std::process::Command::new("chmod")
        .arg("+x")
        .arg(&fake)
        .status()
        .unwrap();
    let mut c = Command::new("bash");
    c.arg(&sbatch).args(["sets/m.csv", "results/v2", "results/v1"]);
    for v in SHARD_VARS {
        c.env_remove(v);
    }
    c.env(
        "PATH",
        format!("{}:{}", dir.path().display(), std::env::var("PATH").unwrap_or_default()),
    );
    let r = run(c, dir.path(), "submit");
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let calls = std::fs::read_to_string(&log).unwrap();
    let calls: Vec<&str> = calls.lines().collect();
    assert_eq!(calls.len(), 2, "{calls:?}");
    assert!(
        calls[0].contains("batch.sbatch sets/m.csv results/v2 results/v1"),
        "{}",
        calls[0]
    );
    assert!(
        calls[1].contains("--dependency=afterany:4242")
            && calls[1].contains("--wrap=stereoservo report results/v2")
            && calls[1].contains("--baseline results/v1"),
        "{}",
        calls[1]
    );
}
