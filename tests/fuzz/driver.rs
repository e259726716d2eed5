//! Runs a target's cases in a child process (this test binary again, test
//! `fuzz_child`), so that an abort (the allocation guard, the watchdog, a stack
//! overflow) ends one case, not the run. The parent reads the child's progress lines,
//! and when the child dies it regenerates the case's input from (seed, case), saves it,
//! and starts a new child at the next case.
//!
//! Child protocol, one line each on stdout: `@case N` before case N runs, `@fail N
//! message` when it failed without killing the process, `@depth N D` after case N (the
//! depth it reached, `common::reach`), `@done N` at the end. A case that kills its
//! process reports no depth: it counts as depth 0.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::Input;
use crate::mutate::Rng;
use crate::{TARGETS, Target, guard};

/// How long a run goes on.
#[derive(Debug, Clone, Copy)]
pub enum Budget {
    /// This many cases.
    Cases(u64),
    /// For this long (the last case started before the end finishes).
    Seconds(f64),
}

/// One failed case.
#[derive(Debug, Clone)]
pub struct Failure {
    /// The case number (or the corpus file's index in a replay).
    pub case: u64,
    /// What went wrong, on one line.
    pub what: String,
    /// The failure with its numbers blanked: the same bug found twice has one signature.
    pub signature: String,
    /// Where its input was saved.
    pub saved: Option<PathBuf>,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct Report {
    pub target: &'static str,
    pub seed: u64,
    pub cases: u64,
    pub seconds: f64,
    pub failures: Vec<Failure>,
    pub children: usize,
    /// What the cases reached (see `common::note`).
    pub stats: std::collections::BTreeMap<String, u64>,
    /// The target's depths (see `Target::depths`).
    pub levels: &'static [crate::Depth],
    /// `reached[d]`: the cases whose deepest level was `d` (0: none of them).
    pub reached: Vec<u64>,
}

impl Report {
    /// The cases that got at least as far as `level` (1-based).
    pub fn reaching(&self, level: usize) -> u64 {
        self.reached.iter().skip(level).sum()
    }

    fn add_depths(&mut self, depths: &[u64]) {
        for &d in depths {
            let d = (d as usize).min(self.levels.len());
            if self.reached.len() <= d {
                self.reached.resize(d + 1, 0);
            }
            self.reached[d] += 1;
        }
    }

    pub fn cases_per_s(&self) -> f64 {
        self.cases as f64 / self.seconds.max(1e-9)
    }

    /// The failures grouped by signature: (signature, count, first failure).
    pub fn by_signature(&self) -> Vec<(String, usize, &Failure)> {
        let mut groups: Vec<(String, usize, &Failure)> = Vec::new();
        for f in &self.failures {
            match groups.iter_mut().find(|g| g.0 == f.signature) {
                Some(g) => g.1 += 1,
                None => groups.push((f.signature.clone(), 1, f)),
            }
        }
        groups
    }

    pub fn print(&self) {
        println!(
            "fuzz {}: seed {}, {} cases in {:.1} s ({:.1} cases/s), {} failures, {} child processes",
            self.target,
            self.seed,
            self.cases,
            self.seconds,
            self.cases_per_s(),
            self.failures.len(),
            self.children
        );
        if !self.stats.is_empty() {
            let s: Vec<String> = self.stats.iter().map(|(k, v)| format!("{k} {v}")).collect();
            println!("  reached: {}", s.join(", "));
        }
        if !self.levels.is_empty() {
            let s: Vec<String> = self
                .levels
                .iter()
                .enumerate()
                .map(|(i, l)| format!("{} {}/{}", l.name, self.reaching(i + 1), self.cases))
                .collect();
            println!("  depth: {}", s.join(", "));
        }
        for (_, n, f) in self.by_signature() {
            let saved = f
                .saved
                .as_ref()
                .map(|p| format!(" [input: {}]", p.display()))
                .unwrap_or_default();
            println!("  {n}× e.g. case {}: {}{saved}", f.case, f.what);
        }
    }
}

/// The failure's kind: its text up to the first quoted value, numbers blanked, with
/// the panic's or allocation's callers (`[at …]`, `[in …]`) kept; the case and seed of
/// the guard lines left out.
fn signature(what: &str) -> String {
    let head = what.split(" in target ").next().unwrap_or(what);
    let head = head.split('"').next().unwrap_or(head);
    let callers = ["[at ", "[in "]
        .iter()
        .find_map(|m| what.find(m).map(|i| &what[i..]))
        .map(|c| c.split(']').next().unwrap_or(c).to_string() + "]")
        .unwrap_or_default();
    let mut s = String::new();
    for c in head.chars().chain(" ".chars()).chain(callers.chars()) {
        if c.is_ascii_digit() {
            if !s.ends_with('#') {
                s.push('#');
            }
        } else {
            s.push(c);
        }
    }
    s.trim().chars().take(300).collect()
}

/// The child's side: runs the job in `STEREOSERVO_FUZZ_JOB`, printing the protocol lines.
pub fn child_main(job: &str) {
    guard::install_quiet_panic_hook();
    let limit = std::env::var("STEREOSERVO_FUZZ_CASE_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    guard::start_watchdog(Duration::from_secs(limit));
    let words: Vec<&str> = job.split_whitespace().collect();
    let target = TARGETS
        .iter()
        .find(|t| Some(&t.name) == words.get(1))
        .unwrap_or_else(|| panic!("job {job:?}: no such target"));
    let out = std::io::stdout();
    let say = |line: String| {
        let mut o = out.lock();
        let _ = writeln!(o, "{line}");
        let _ = o.flush();
    };
    match words[0] {
        "gen" => {
            let num = |i: usize| words.get(i).and_then(|s| s.parse::<u64>().ok()).expect("job number");
            let (seed, first, cases, deadline_ms) = (num(2), num(3), num(4), num(5));
            let start = Instant::now();
            let mut done = 0;
            while done < cases && (start.elapsed().as_millis() as u64) < deadline_ms {
                let case = first + done;
                say(format!("@case {case}"));
                guard::begin_case(target.name, seed, case);
                crate::common::take_depth();
                let result = match generate(target, seed, case) {
                    Ok(input) => run_case(target, &input),
                    Err(what) => Err(what),
                };
                if let Err(what) = result {
                    say(format!("@fail {case} {what}"));
                }
                say(format!("@depth {case} {}", crate::common::take_depth()));
                done += 1;
                // After every case: an abort later loses nothing.
                say(format!("@stats 0 {}", crate::common::stats_line()));
            }
            say(format!("@stats 0 {}", crate::common::stats_line()));
            say(format!("@done {done}"));
        }
        "replay" => {
            let files = std::env::var("STEREOSERVO_FUZZ_FILES").unwrap_or_default();
            let files: Vec<&str> = files.lines().filter(|l| !l.is_empty()).collect();
            for (i, f) in files.iter().enumerate() {
                say(format!("@case {i}"));
                guard::begin_case(target.name, 0, i as u64);
                crate::common::take_depth();
                let result = match Input::load(Path::new(f)) {
                    Ok(input) => run_case(target, &input),
                    Err(e) => Err(format!("cannot read {f}: {e}")),
                };
                if let Err(what) = result {
                    say(format!("@fail {i} {what}"));
                }
                say(format!("@depth {i} {}", crate::common::take_depth()));
            }
            say(format!("@stats 0 {}", crate::common::stats_line()));
            say(format!("@done {}", files.len()));
        }
        other => panic!("job {other:?}"),
    }
}

/// The input of a case; `Err` when the generator itself panicked (a harness bug).
fn generate(target: &Target, seed: u64, case: u64) -> Result<Input, String> {
    std::panic::catch_unwind(|| (target.generate)(&mut Rng::for_case(seed, case)))
        .map_err(|_| format!("the generator panicked (a bug of the harness): {:?}", guard::end_case()))
}

/// Runs one case, panics caught: `Err` on a panic (even one the library caught
/// itself) or a failed check.
fn run_case(target: &Target, input: &Input) -> Result<(), String> {
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| (target.execute)(input)));
    let panic = guard::end_case();
    let what = match (result, panic) {
        (Ok(Ok(())), None) => return Ok(()),
        (Ok(Ok(())), Some(p)) => format!("panic (caught inside the library): {p}"),
        (Ok(Err(check)), None) => format!("check failed: {check}"),
        (Ok(Err(check)), Some(p)) => format!("check failed: {check} (after a panic: {p})"),
        (Err(_), p) => format!("panic: {}", p.unwrap_or_else(|| "?".into())),
    };
    let one: String = what.replace(['\n', '\r'], " ⏎ ").chars().take(600).collect();
    Err(one)
}

/// What one child process did.
struct ChildRun {
    last_case: Option<u64>,
    done: Option<u64>,
    fails: Vec<(u64, String)>,
    crashed: Option<String>,
    stats: Vec<(String, u64)>,
    depths: Vec<u64>,
}

fn spawn_child(job: &str, files: &str, case_limit: Duration) -> ChildRun {
    let exe = std::env::current_exe().expect("test binary");
    let mut child = Command::new(exe)
        .args([
            "--exact",
            "fuzz_child",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
            "-q",
        ])
        .env("STEREOSERVO_FUZZ_JOB", job)
        .env("STEREOSERVO_FUZZ_FILES", files)
        .env("STEREOSERVO_FUZZ_CASE_SECONDS", case_limit.as_secs().max(1).to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn the fuzz child");
    let pid = child.id();
    let mut stderr = child.stderr.take().expect("piped");
    let err_reader = std::thread::spawn(move || {
        let mut buf = Vec::new();
        let _ = stderr.read_to_end(&mut buf);
        let s = String::from_utf8_lossy(&buf).into_owned();
        let keep = s.len().saturating_sub(16 << 10);
        s[s.floor_char_boundary(keep)..].to_string()
    });
    let mut run = ChildRun {
        last_case: None,
        done: None,
        fails: Vec::new(),
        crashed: None,
        stats: Vec::new(),
        depths: Vec::new(),
    };
    for line in BufReader::new(child.stdout.take().expect("piped")).lines() {
        let Ok(line) = line else { break };
        let mut parts = line.splitn(3, ' ');
        let (tag, n, rest) = (parts.next(), parts.next(), parts.next().unwrap_or(""));
        let n = n.and_then(|n| n.parse::<u64>().ok());
        match (tag, n) {
            (Some("@case"), Some(n)) => run.last_case = Some(n),
            (Some("@fail"), Some(n)) => run.fails.push((n, rest.to_string())),
            (Some("@done"), Some(n)) => run.done = Some(n),
            (Some("@depth"), Some(_)) => run.depths.extend(rest.trim().parse::<u64>().ok()),
            (Some("@stats"), _) => {
                run.stats.extend(
                    rest.split(';')
                        .filter_map(|kv| kv.split_once('='))
                        .filter_map(|(k, v)| Some((k.to_string(), v.parse().ok()?))),
                );
            }
            _ => {}
        }
    }
    let status = child.wait().expect("wait for the fuzz child");
    let err = err_reader.join().unwrap_or_default();
    let _ = std::fs::remove_dir_all(
        PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
            .join("fuzz-work")
            .join(pid.to_string()),
    );
    if run.done.is_none() || !status.success() {
        let guard_line = err.lines().rev().find(|l| l.starts_with("fuzz-guard:"));
        let what = match guard_line {
            Some(l) => l.trim_start_matches("fuzz-guard: ").to_string(),
            None => {
                let tail: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
                let tail = tail[tail.len().saturating_sub(3)..].join(" | ");
                format!("process died ({status}): {tail}")
            }
        };
        run.crashed = Some(what);
    }
    run
}

/// Runs `target` from `seed` for `budget` in child processes, each case within
/// `case_limit`. Failing inputs are saved under `save_dir` (at most three per signature).
pub fn fuzz(target: &'static Target, seed: u64, budget: Budget, case_limit: Duration, save_dir: &Path) -> Report {
    let start = Instant::now();
    let (max_cases, deadline) = match budget {
        Budget::Cases(n) => (n, None),
        Budget::Seconds(s) => (u64::MAX, Some(start + Duration::from_secs_f64(s))),
    };
    let mut report = Report {
        target: target.name,
        seed,
        cases: 0,
        seconds: 0.0,
        failures: Vec::new(),
        children: 0,
        stats: Default::default(),
        levels: target.depths,
        reached: Vec::new(),
    };
    let mut saved_per_signature: HashMap<String, usize> = HashMap::new();
    let mut next = 0u64;
    while next < max_cases {
        let remaining_ms = match deadline {
            Some(d) => match d.checked_duration_since(Instant::now()) {
                Some(r) if r.as_millis() > 0 => r.as_millis() as u64,
                _ => break,
            },
            None => u64::MAX / 2,
        };
        let job = format!("gen {} {seed} {next} {} {remaining_ms}", target.name, max_cases - next);
        let run = spawn_child(&job, "", case_limit);
        report.children += 1;
        for (k, v) in &run.stats {
            *report.stats.entry(k.clone()).or_default() += v;
        }
        report.add_depths(&run.depths);
        let mut record = |case: u64, what: String| {
            let sig = signature(&what);
            let n = saved_per_signature.entry(sig.clone()).or_default();
            let saved = (*n < 3)
                .then(|| {
                    let input = generate(target, seed, case).ok()?;
                    input.save(&save_dir.join(target.name), &format!("{seed}-{case}")).ok()
                })
                .flatten();
            *n += 1;
            report.failures.push(Failure {
                case,
                what,
                signature: sig,
                saved,
            });
        };
        for (case, what) in run.fails {
            record(case, what);
        }
        match (run.crashed, run.last_case) {
            (None, _) => {
                next += run.done.unwrap_or(0);
                break;
            }
            (Some(what), Some(case)) => {
                record(case, what);
                next = case + 1;
            }
            (Some(what), None) => {
                record(next, format!("the child died before its first case: {what}"));
                break;
            }
        }
        if report.children > 10_000 {
            break;
        }
    }
    report.cases = next;
    // The cases that killed their process: depth 0.
    let counted: u64 = report.reached.iter().sum();
    report.add_depths(&vec![0; next.saturating_sub(counted) as usize]);
    report.seconds = start.elapsed().as_secs_f64();
    report
}

/// Replays saved inputs of `target` (each failure's `saved` is the file replayed).
pub fn replay(target: &'static Target, files: &[PathBuf], case_limit: Duration) -> Report {
    let start = Instant::now();
    let mut report = Report {
        target: target.name,
        seed: 0,
        cases: 0,
        seconds: 0.0,
        failures: Vec::new(),
        children: 0,
        stats: Default::default(),
        levels: target.depths,
        reached: Vec::new(),
    };
    let mut first = 0usize;
    while first < files.len() {
        let list: Vec<String> = files[first..].iter().map(|p| p.display().to_string()).collect();
        let run = spawn_child(&format!("replay {}", target.name), &list.join("\n"), case_limit);
        report.children += 1;
        report.add_depths(&run.depths);
        let mut push = |i: u64, what: String| {
            let file = files.get(first + i as usize).cloned();
            report.failures.push(Failure {
                case: first as u64 + i,
                signature: signature(&what),
                what,
                saved: file,
            });
        };
        for (i, what) in run.fails {
            push(i, what);
        }
        match (run.crashed, run.last_case) {
            (None, _) => break,
            (Some(what), Some(i)) => {
                push(i, what);
                first += i as usize + 1;
            }
            (Some(what), None) => {
                push(0, format!("the child died before its first input: {what}"));
                break;
            }
        }
    }
    report.cases = files.len() as u64;
    let counted: u64 = report.reached.iter().sum();
    report.add_depths(&vec![0; report.cases.saturating_sub(counted) as usize]);
    report.seconds = start.elapsed().as_secs_f64();
    report
}
