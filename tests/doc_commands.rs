//! Every command of every fenced `sh` block in README.md and docs/*.md, run as written.
//!
//! Each `sh` block carries an annotation, an HTML comment just before its fence (blank
//! lines may stand between), saying what its commands do or why one cannot run here:
//!
//! ```text
//! <!-- doc-test: exit=0 stdout~"calibration: valid" -->
//!
//! <!-- doc-test
//! setup: mkdir -p sets && printf 'name,recording,config\npaper,../fixtures/paper,\n' > sets/regression.csv
//! 1: skip="needs ROS 2: ros2 bag record"
//! 2-3: exit=0 stderr~"read as a ROS 2 bag"
//! 4: run-as="stereoservo process fixtures/ros2-bag-tf --tf-parent base_link --tf-child tool0" exit=0
//! -->
//! ```
//!
//! A line without `N:` or `N-M:` applies to every command of the block (commands are the
//! block's lines, `\`-continued lines joined, blank and `#` lines left out, numbered from 1).
//! Keys:
//! - `skip="reason"`: not run (a reason is required);
//! - `exit=N`: run, and exit with N (every command run needs it: a command with neither
//!   `exit` nor `skip` fails the test, so a new block is checked or says why not);
//! - `stdout~"text"`, `stderr~"text"`: what it prints contains the text (repeatable);
//! - `file=PATH`: the command leaves that file (relative to the working folder);
//!   `file~"PATH: text"`: and the file contains the text;
//! - `same-commands=A,B`: summaries A and B have the same per-frame `command_robot_mm`
//!   and skip reasons, byte for byte;
//! - `background`: started, and waited for (and checked) after the block's other commands:
//!   the two terminals of a `run` / `plant` pair;
//! - `needs=live`: run only when the binary has the `live` feature (`--all-features`);
//! - `run-as="command"` with `because="reason"`: run this instead — only where the
//!   annotation says why, for a slow command run smaller (fewer seeds) or a placeholder
//!   stood in for (`run-as` without `because` fails);
//! - `timeout=S`: seconds before the command is killed and fails (default 120);
//! - `setup: shell`: run before the block (must exit 0), e.g. to make its inputs.
//!
//! Each markdown file runs in a fresh working folder of its own, with a copy of
//! `fixtures/` and `stereoservo` (this build's binary) first on `PATH`; the blocks of a
//! file run in order in the same folder, so a later block sees what an earlier one wrote.
//! `cargo run --release --` and `target/release/stereoservo` are read as `stereoservo`,
//! and the Zenoh port 7447 of the docs is replaced by a free port, one per block, so that
//! the test can run beside other tests.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const DEFAULT_TIMEOUT_S: u64 = 120;

/// What the annotation says of one command.
#[derive(Default, Debug, Clone)]
struct Expect {
    skip: Option<String>,
    exit: Option<i32>,
    stdout: Vec<String>,
    stderr: Vec<String>,
    files: Vec<String>,
    file_texts: Vec<(String, String)>,
    same_commands: Option<(String, String)>,
    background: bool,
    needs_live: bool,
    run_as: Option<String>,
    because: Option<String>,
    timeout_s: Option<u64>,
}

/// One `sh` block of a markdown file.
#[derive(Debug)]
struct Block {
    /// Line of its opening fence (1-based).
    line: usize,
    commands: Vec<String>,
    setup: Vec<String>,
    expect: Vec<Expect>,
    /// Problems with its annotation.
    errors: Vec<String>,
}

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The `sh` blocks of a markdown text, with their annotations parsed.
fn blocks(text: &str) -> Vec<Block> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let t = lines[i].trim_start();
        let Some(info) = t.strip_prefix("```") else {
            i += 1;
            continue;
        };
        let start = i;
        let mut end = i + 1;
        while end < lines.len() && !lines[end].trim_start().starts_with("```") {
            end += 1;
        }
        if info.trim() == "sh" {
            out.push(block(&lines, start, end));
        }
        i = end + 1;
    }
    out
}

fn block(lines: &[&str], start: usize, end: usize) -> Block {
    let mut commands: Vec<String> = Vec::new();
    let mut pending = String::new();
    for l in &lines[start + 1..end.min(lines.len())] {
        let t = l.trim();
        if pending.is_empty() && (t.is_empty() || t.starts_with('#')) {
            continue;
        }
        match t.strip_suffix('\\') {
            Some(head) => {
                pending.push_str(head);
                pending.push(' ');
            }
            None => {
                pending.push_str(t);
                commands.push(std::mem::take(&mut pending));
            }
        }
    }
    if !pending.is_empty() {
        commands.push(pending);
    }
    let mut b = Block {
        line: start + 1,
        expect: vec![Expect::default(); commands.len()],
        commands,
        setup: Vec::new(),
        errors: Vec::new(),
    };
    match annotation(lines, start) {
        Some(body) => parse_annotation(&body, &mut b),
        None => b.errors.push("no doc-test annotation before the block".into()),
    }
    b
}

/// The body of the `<!-- doc-test … -->` comment that ends on the last non-blank line
/// before line `fence`, one string per line (the single-line form gives one).
fn annotation(lines: &[&str], fence: usize) -> Option<Vec<String>> {
    let mut k = fence;
    while k > 0 && lines[k - 1].trim().is_empty() {
        k -= 1;
    }
    if k == 0 || !lines[k - 1].trim_end().ends_with("-->") {
        return None;
    }
    let last = k - 1;
    let mut first = last;
    while !lines[first].contains("<!--") {
        if first == 0 {
            return None;
        }
        first -= 1;
    }
    let opening = lines[first].trim();
    let rest = opening.strip_prefix("<!--")?.trim_start().strip_prefix("doc-test")?;
    let mut body = Vec::new();
    let head = rest.trim_start_matches(':').trim();
    let head = if first == last {
        head.strip_suffix("-->").unwrap_or(head).trim()
    } else {
        head
    };
    if !head.is_empty() {
        body.push(head.to_string());
    }
    for (k, l) in lines.iter().enumerate().take(last + 1).skip(first + 1) {
        let t = l.trim();
        let t = if k == last {
            t.strip_suffix("-->").unwrap_or(t).trim()
        } else {
            t
        };
        if !t.is_empty() {
            body.push(t.to_string());
        }
    }
    Some(body)
}

/// `key=value`, `key~value` and bare `key` tokens; a value is a word or a "quoted string"
/// (with `\"` and `\\`).
fn tokens(s: &str) -> Result<Vec<(String, char, String)>, String> {
    let mut out = Vec::new();
    let mut chars = s.chars().peekable();
    loop {
        while chars.peek().is_some_and(|c| c.is_whitespace()) {
            chars.next();
        }
        if chars.peek().is_none() {
            return Ok(out);
        }
        let mut key = String::new();
        while let Some(&c) = chars.peek() {
            if c == '=' || c == '~' || c.is_whitespace() {
                break;
            }
            key.push(c);
            chars.next();
        }
        let op = match chars.peek() {
            Some(&c) if c == '=' || c == '~' => {
                chars.next();
                c
            }
            _ => {
                out.push((key, ' ', String::new()));
                continue;
            }
        };
        let mut value = String::new();
        if chars.peek() == Some(&'"') {
            chars.next();
            loop {
                match chars.next() {
                    Some('\\') => value.extend(chars.next()),
                    Some('"') => break,
                    Some(c) => value.push(c),
                    None => return Err(format!("unterminated quote after {key}{op}")),
                }
            }
        } else {
            while let Some(&c) = chars.peek() {
                if c.is_whitespace() {
                    break;
                }
                value.push(c);
                chars.next();
            }
        }
        out.push((key, op, value));
    }
}

/// The commands a `N:` / `N-M:` selector names (0-based), or None for "every command".
fn selector(line: &str, n: usize) -> Result<(Option<std::ops::RangeInclusive<usize>>, &str), String> {
    let Some((sel, rest)) = line.split_once(':') else {
        return Ok((None, line));
    };
    let sel = sel.trim();
    if sel.is_empty() || !sel.chars().all(|c| c.is_ascii_digit() || c == '-') {
        return Ok((None, line));
    }
    let (a, b) = sel.split_once('-').unwrap_or((sel, sel));
    let (a, b): (usize, usize) = (
        a.parse().map_err(|_| format!("bad selector {sel}"))?,
        b.parse().map_err(|_| format!("bad selector {sel}"))?,
    );
    if a == 0 || b < a || b > n {
        return Err(format!("selector {sel}: the block has {n} commands"));
    }
    Ok((Some(a - 1..=b - 1), rest))
}

fn parse_annotation(body: &[String], b: &mut Block) {
    for line in body {
        if let Some(cmd) = line.strip_prefix("setup:") {
            b.setup.push(cmd.trim().to_string());
            continue;
        }
        let (range, rest) = match selector(line, b.commands.len()) {
            Ok(x) => x,
            Err(e) => {
                b.errors.push(e);
                continue;
            }
        };
        let toks = match tokens(rest) {
            Ok(t) => t,
            Err(e) => {
                b.errors.push(e);
                continue;
            }
        };
        let range = range.unwrap_or(0..=b.commands.len().saturating_sub(1));
        for k in range.filter(|&k| k < b.commands.len()) {
            for (key, op, value) in &toks {
                if let Err(e) = apply(&mut b.expect[k], key, *op, value) {
                    b.errors.push(format!("command {}: {e}", k + 1));
                }
            }
        }
    }
    for (k, e) in b.expect.iter().enumerate() {
        if e.run_as.is_some() && e.because.is_none() {
            b.errors
                .push(format!("command {}: run-as=… without because=\"…\"", k + 1));
        }
    }
}

fn apply(e: &mut Expect, key: &str, op: char, value: &str) -> Result<(), String> {
    match (key, op) {
        ("skip", '=') if !value.trim().is_empty() => e.skip = Some(value.to_string()),
        ("skip", _) => return Err("skip needs a reason: skip=\"…\"".into()),
        ("exit", '=') => e.exit = Some(value.parse().map_err(|_| format!("exit={value}: not a number"))?),
        ("stdout", '~') => e.stdout.push(value.to_string()),
        ("stderr", '~') => e.stderr.push(value.to_string()),
        ("file", '=') => e.files.push(value.to_string()),
        ("file", '~') => {
            let (path, text) = value
                .split_once(": ")
                .ok_or_else(|| format!("file~{value:?}: \"PATH: text\""))?;
            e.file_texts.push((path.to_string(), text.to_string()));
        }
        ("same-commands", '=') => {
            let (a, b) = value
                .split_once(',')
                .ok_or_else(|| format!("same-commands={value}: two summaries, A,B"))?;
            e.same_commands = Some((a.to_string(), b.to_string()));
        }
        ("background", ' ') => e.background = true,
        ("needs", '=') if value == "live" => e.needs_live = true,
        ("run-as", '=') if !value.trim().is_empty() => e.run_as = Some(value.to_string()),
        ("because", '=') if !value.trim().is_empty() => e.because = Some(value.to_string()),
        ("timeout", '=') => e.timeout_s = Some(value.parse().map_err(|_| format!("timeout={value}: not a number"))?),
        _ => return Err(format!("unknown key {key}{op}{value}")),
    }
    Ok(())
}

/// A free TCP port on 127.0.0.1 (bound, read, released).
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0");
    l.local_addr().expect("addr").port()
}

/// The command as this test runs it.
fn as_run(cmd: &str, port: u16) -> String {
    cmd.replace("cargo run --release -- ", "stereoservo ")
        .replace("target/release/stereoservo ", "stereoservo ")
        .replace("tcp/127.0.0.1:7447", &format!("tcp/127.0.0.1:{port}"))
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("create folder");
    for entry in std::fs::read_dir(from).expect("read folder") {
        let entry = entry.expect("entry");
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if entry.file_type().expect("type").is_dir() {
            copy_dir(&src, &dst);
        } else {
            std::fs::copy(&src, &dst).expect("copy file");
        }
    }
}

/// A working folder: `fixtures/` copied, `bin/stereoservo` this build's binary.
struct Work {
    _dir: tempfile::TempDir,
    root: PathBuf,
    logs: PathBuf,
    path: String,
}

impl Work {
    fn new() -> Self {
        let dir = tempfile::tempdir().expect("temporary folder");
        let root = dir.path().join("work");
        copy_dir(&repo().join("fixtures"), &root.join("fixtures"));
        let bin = dir.path().join("bin");
        std::fs::create_dir_all(&bin).expect("bin");
        std::os::unix::fs::symlink(env!("CARGO_BIN_EXE_stereoservo"), bin.join("stereoservo")).expect("symlink");
        let logs = dir.path().join("logs");
        std::fs::create_dir_all(&logs).expect("logs");
        let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
        Self {
            _dir: dir,
            root,
            logs,
            path,
        }
    }
}

/// A command started: its child (in a process group of its own) and its output files.
struct Running {
    what: String,
    child: Child,
    out: PathBuf,
    err: PathBuf,
    started: Instant,
    timeout: Duration,
}

impl Running {
    fn kill(&mut self) {
        let _ = Command::new("kill")
            .args(["-KILL", "--", &format!("-{}", self.child.id())])
            .status();
        let _ = self.child.wait();
    }

    /// Waits for the end (bounded): the exit code, stdout and stderr.
    fn finish(mut self) -> Result<(Option<i32>, String, String), String> {
        loop {
            match self.child.try_wait() {
                Ok(Some(status)) => {
                    let read = |p: &Path| String::from_utf8_lossy(&std::fs::read(p).unwrap_or_default()).into_owned();
                    return Ok((status.code(), read(&self.out), read(&self.err)));
                }
                Ok(None) if self.started.elapsed() > self.timeout => {
                    self.kill();
                    return Err(format!("{}: still running after {:?}, killed", self.what, self.timeout));
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(50)),
                Err(e) => return Err(format!("{}: wait: {e}", self.what)),
            }
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            self.kill();
        }
    }
}

fn start(work: &Work, what: String, cmd: &str, timeout: Duration, n: usize) -> Result<Running, String> {
    use std::os::unix::process::CommandExt;
    let out = work.logs.join(format!("{n}.out"));
    let err = work.logs.join(format!("{n}.err"));
    let file = |p: &Path| std::fs::File::create(p).map_err(|e| format!("{}: {e}", p.display()));
    let child = Command::new("sh")
        .arg("-c")
        .arg(cmd)
        .current_dir(&work.root)
        .env("PATH", &work.path)
        .stdin(Stdio::null())
        .stdout(file(&out)?)
        .stderr(file(&err)?)
        .process_group(0)
        .spawn()
        .map_err(|e| format!("{what}: sh: {e}"))?;
    Ok(Running {
        what,
        child,
        out,
        err,
        started: Instant::now(),
        timeout,
    })
}

/// Every frame's command and skip reason of a summary (JSON text of each).
fn commands(path: &Path) -> Result<Vec<(String, String)>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let frames = v["frames"]
        .as_array()
        .ok_or_else(|| format!("{}: no frames", path.display()))?;
    Ok(frames
        .iter()
        .map(|f| (f["command_robot_mm"].to_string(), f["skipped"].to_string()))
        .collect())
}

/// Whether a finished command did what its annotation says.
fn check(work: &Work, what: &str, e: &Expect, code: Option<i32>, stdout: &str, stderr: &str) -> Vec<String> {
    let mut bad = Vec::new();
    let shown = || format!("\n--- stdout:\n{}\n--- stderr:\n{}", tail(stdout), tail(stderr));
    if code != e.exit {
        bad.push(format!("{what}: exit {code:?}, the doc says {:?}{}", e.exit, shown()));
    }
    for s in &e.stdout {
        if !stdout.contains(s.as_str()) {
            bad.push(format!("{what}: stdout has no {s:?}{}", shown()));
        }
    }
    for s in &e.stderr {
        if !stderr.contains(s.as_str()) {
            bad.push(format!("{what}: stderr has no {s:?}{}", shown()));
        }
    }
    for f in &e.files {
        if !work.root.join(f).is_file() {
            bad.push(format!("{what}: no file {f}"));
        }
    }
    for (f, text) in &e.file_texts {
        match std::fs::read_to_string(work.root.join(f)) {
            Ok(content) if content.contains(text.as_str()) => {}
            Ok(_) => bad.push(format!("{what}: {f} has no {text:?}")),
            Err(err) => bad.push(format!("{what}: {f}: {err}")),
        }
    }
    if let Some((a, b)) = &e.same_commands {
        match (commands(&work.root.join(a)), commands(&work.root.join(b))) {
            (Ok(x), Ok(y)) if x == y => {}
            (Ok(x), Ok(y)) => {
                let differ = x.iter().zip(&y).filter(|(p, q)| p != q).count();
                bad.push(format!(
                    "{what}: {a} ({} frames) and {b} ({} frames) differ in {differ} frames' commands",
                    x.len(),
                    y.len()
                ));
            }
            (Err(err), _) | (_, Err(err)) => bad.push(format!("{what}: {err}")),
        }
    }
    bad
}

fn tail(s: &str) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}

/// Runs the commands of one markdown file; every problem, one string each.
fn run_file(rel: &str) -> Vec<String> {
    let text = std::fs::read_to_string(repo().join(rel)).expect("read markdown");
    let work = Work::new();
    let mut failures = Vec::new();
    let mut n = 0;
    for b in blocks(&text) {
        let here = format!("{rel}:{}", b.line);
        failures.extend(b.errors.iter().map(|e| format!("{here}: {e}")));
        if !b.errors.is_empty() {
            continue;
        }
        let port = free_port();
        for (k, s) in b.setup.iter().enumerate() {
            n += 1;
            let what = format!("{here} setup {}: {s}", k + 1);
            let done = start(
                &work,
                what.clone(),
                &as_run(s, port),
                Duration::from_secs(DEFAULT_TIMEOUT_S),
                n,
            )
            .and_then(Running::finish);
            match done {
                Ok((Some(0), _, _)) => {}
                Ok((code, out, err)) => failures.push(format!("{what}: exit {code:?}\n{}\n{}", tail(&out), tail(&err))),
                Err(e) => failures.push(e),
            }
        }
        let mut background: Vec<(Running, Expect)> = Vec::new();
        for (k, (cmd, e)) in b.commands.iter().zip(&b.expect).enumerate() {
            let what = format!("{here} command {}: {cmd}", k + 1);
            if let Some(why) = &e.skip {
                eprintln!("skipped {what} ({why})");
                continue;
            }
            if e.exit.is_none() {
                failures.push(format!("{what}: neither exit=… nor skip=\"…\" in its annotation"));
                continue;
            }
            if e.needs_live && !cfg!(feature = "live") {
                eprintln!("skipped {what} (needs the feature live)");
                continue;
            }
            let run = as_run(e.run_as.as_deref().unwrap_or(cmd), port);
            let timeout = Duration::from_secs(e.timeout_s.unwrap_or(DEFAULT_TIMEOUT_S));
            n += 1;
            let t0 = Instant::now();
            let running = match start(&work, what.clone(), &run, timeout, n) {
                Ok(r) => r,
                Err(err) => {
                    failures.push(err);
                    continue;
                }
            };
            if e.background {
                background.push((running, e.clone()));
                continue;
            }
            match running.finish() {
                Ok((code, out, err)) => failures.extend(check(&work, &what, e, code, &out, &err)),
                Err(err) => failures.push(err),
            }
            eprintln!("ran {what} as `{run}` in {:.1} s", t0.elapsed().as_secs_f64());
        }
        for (running, e) in background {
            let what = running.what.clone();
            match running.finish() {
                Ok((code, out, err)) => failures.extend(check(&work, &what, &e, code, &out, &err)),
                Err(err) => failures.push(err),
            }
        }
    }
    failures
}

fn assert_runs(rel: &str) {
    let failures = run_file(rel);
    assert!(
        failures.is_empty(),
        "{} doc command(s) of {rel} did not run as written:\n\n{}",
        failures.len(),
        failures.join("\n\n")
    );
}

/// The markdown files with a test of their own below; every other docs/*.md is run by
/// `other_docs_run_as_written`.
const OWN_TESTS: [&str; 4] = ["README.md", "docs/live.md", "docs/logging.md", "docs/benchmarks.md"];

#[test]
fn readme_runs_as_written() {
    assert_runs("README.md");
}

#[test]
fn live_doc_runs_as_written() {
    assert_runs("docs/live.md");
}

#[test]
fn logging_doc_runs_as_written() {
    assert_runs("docs/logging.md");
}

#[test]
fn benchmarks_doc_runs_as_written() {
    assert_runs("docs/benchmarks.md");
}

#[test]
fn other_docs_run_as_written() {
    let mut files: Vec<String> = std::fs::read_dir(repo().join("docs"))
        .expect("read docs")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".md"))
        .map(|n| format!("docs/{n}"))
        .filter(|n| !OWN_TESTS.contains(&n.as_str()))
        .collect();
    files.sort();
    let failures: Vec<String> = files.iter().flat_map(|f| run_file(f)).collect();
    assert!(
        failures.is_empty(),
        "{} doc command(s) did not run as written:\n\n{}",
        failures.len(),
        failures.join("\n\n")
    );
}

/// The extraction and the annotation rules themselves, on a small text: a block without
/// an annotation, a command without an expectation and an unknown key are each reported.
#[test]
fn annotations_are_required_and_parsed() {
    let md = "intro\n\n<!-- doc-test: exit=0 stdout~\"a \\\"b\\\"\" -->\n```sh\necho 'a \"b\"'   # c\nls \\\n  -l\n```\n\n\
              ```sh\necho no annotation\n```\n\n<!-- doc-test\n1: skip=\"why\"\n2: file=x\n-->\n\n```sh\none\ntwo\n```\n\n\
              <!-- doc-test: exit=0 colour=red -->\n```sh\nx\n```\n```text\nnot a command\n```\n";
    let bs = blocks(md);
    assert_eq!(bs.len(), 4);
    assert_eq!(bs[0].commands, ["echo 'a \"b\"'   # c", "ls  -l"]);
    assert!(bs[0].errors.is_empty(), "{:?}", bs[0].errors);
    assert_eq!(bs[0].expect[1].exit, Some(0));
    assert_eq!(bs[0].expect[0].stdout, ["a \"b\""]);
    assert_eq!(bs[1].errors, ["no doc-test annotation before the block"]);
    assert!(bs[2].errors.is_empty(), "{:?}", bs[2].errors);
    assert_eq!(bs[2].expect[0].skip.as_deref(), Some("why"));
    assert_eq!((bs[2].expect[1].exit, bs[2].expect[1].files.len()), (None, 1));
    assert_eq!(bs[3].errors.len(), 1, "{:?}", bs[3].errors);
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    for b in &bs {
        *counts
            .entry(if b.errors.is_empty() { "ok" } else { "bad" })
            .or_default() += 1;
    }
    assert_eq!(counts, BTreeMap::from([("bad", 2), ("ok", 2)]));
}
