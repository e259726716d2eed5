//! What the targets share: the input of a case (bytes, or a few named files), the
//! per-process work folder, and the checks of the contract "exit 2 with one line, or
//! the frame skipped with its reason": opening and reading a recording through, the
//! pipeline on it, and the command line.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use stereoservo::StageConfigs;
use stereoservo::pipeline::{ProcessError, process_recording};
use stereoservo::recording::{RecordingEvent, RecordingOptions, RecordingSource, decode_image, open_recording_with};

/// Counts what the cases reached (opened, frames decoded, pipeline runs, …): the child
/// prints them at its end, the driver adds them up.
pub fn note(what: &'static str, n: u64) {
    let mut m = STATS.lock().unwrap_or_else(|e| e.into_inner());
    *m.entry(what).or_default() += n;
}

static STATS: std::sync::Mutex<std::collections::BTreeMap<&'static str, u64>> =
    std::sync::Mutex::new(std::collections::BTreeMap::new());

/// The depth the running case reached: the largest level passed to [`reach`] since the
/// driver's last [`take_depth`].
static CASE_DEPTH: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Marks that the running case got as far as `level` (1-based, the index + 1 in its
/// target's `depths`): the driver counts, per level, the cases that reached it.
pub fn reach(level: usize) {
    CASE_DEPTH.fetch_max(level, std::sync::atomic::Ordering::Relaxed);
}

/// The depth of the case that just ran, and a reset for the next.
pub fn take_depth() -> usize {
    CASE_DEPTH.swap(0, std::sync::atomic::Ordering::Relaxed)
}

/// The counts since the last call, as `name=n;name=n`.
pub fn stats_line() -> String {
    let m = std::mem::take(&mut *STATS.lock().unwrap_or_else(|e| e.into_inner()));
    m.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(";")
}

/// The input of one case.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// One file's bytes (saved as `<seed>-<case>.bin`).
    Bytes(Vec<u8>),
    /// A few named files (saved as a folder `<seed>-<case>/`).
    Files(Vec<(String, Vec<u8>)>),
}

impl Input {
    /// The bytes of a one-file input (empty for a folder).
    pub fn bytes(&self) -> &[u8] {
        match self {
            Input::Bytes(b) => b,
            Input::Files(_) => &[],
        }
    }

    /// The file `name` of a folder input.
    pub fn file(&self, name: &str) -> Option<&[u8]> {
        match self {
            Input::Files(f) => f.iter().find(|(n, _)| n == name).map(|(_, b)| b.as_slice()),
            Input::Bytes(_) => None,
        }
    }

    /// A digest of the whole input, for the decisions a target takes from it.
    pub fn digest(&self) -> u64 {
        match self {
            Input::Bytes(b) => crate::mutate::hash(b),
            Input::Files(f) => f.iter().fold(0, |h, (n, b)| {
                h.rotate_left(7) ^ crate::mutate::hash(n.as_bytes()) ^ crate::mutate::hash(b)
            }),
        }
    }

    /// Saves the input under `dir` as `<stem>.bin` or `<stem>/`.
    pub fn save(&self, dir: &Path, stem: &str) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(dir)?;
        match self {
            Input::Bytes(b) => {
                let p = dir.join(format!("{stem}.bin"));
                std::fs::write(&p, b)?;
                Ok(p)
            }
            Input::Files(files) => {
                let p = dir.join(stem);
                std::fs::create_dir_all(&p)?;
                for (name, bytes) in files {
                    std::fs::write(p.join(name), bytes)?;
                }
                Ok(p)
            }
        }
    }

    /// Loads a saved input (a file, or a folder of files).
    pub fn load(path: &Path) -> std::io::Result<Input> {
        if path.is_dir() {
            let mut files = Vec::new();
            for e in std::fs::read_dir(path)? {
                let e = e?;
                files.push((e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path())?));
            }
            files.sort();
            Ok(Input::Files(files))
        } else {
            Ok(Input::Bytes(std::fs::read(path)?))
        }
    }
}

/// The repository's root.
pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A bundled fixture.
pub fn fixture(name: &str) -> PathBuf {
    root().join("fixtures").join(name)
}

/// Where this process writes its case files: `<target tmp>/fuzz-work/<pid>` (the
/// driver removes it when the child ends).
pub fn work_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
            .join("fuzz-work")
            .join(std::process::id().to_string());
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("fuzz work folder");
        d
    })
}

/// `text` is one non-empty line.
pub fn one_line(what: &str, text: &str) -> Result<(), String> {
    if text.trim().is_empty() {
        return Err(format!("{what}: empty message"));
    }
    if text.contains(['\n', '\r']) {
        return Err(format!(
            "{what}: message of several lines: \"{}\"",
            text.replace('\n', "\\n").replace('\r', "\\r")
        ));
    }
    Ok(())
}

/// Opens a recording and reads it through, decoding every image with the recording's
/// limits (what the pipeline's decode stage does). `Ok(None)`: it did not open (with a
/// one-line error); `Ok(Some(n))`: `n` frames were read.
pub fn read_through(path: &Path) -> Result<Option<usize>, String> {
    Ok(read_through_with(path, &RecordingOptions::default())?.map(|r| r.frames))
}

/// How far reading a recording through got.
#[derive(Debug, Clone, Copy, Default)]
pub struct ReadThrough {
    /// Frames yielded.
    pub frames: usize,
    /// Images decoded to the recording's size.
    pub decoded: usize,
}

/// The levels of a recording read through: 1 opened, 2 yielded a frame, 3 decoded an
/// image (the first three levels of the recording targets).
pub fn reach_read(read: Option<ReadThrough>) {
    if let Some(r) = read {
        reach(1);
        if r.frames > 0 {
            reach(2);
        }
        if r.decoded > 0 {
            reach(3);
        }
    }
}

/// [`read_through`] with the options of a bag without the project's metadata; also
/// counts the images decoded.
pub fn read_through_with(path: &Path, opts: &RecordingOptions) -> Result<Option<ReadThrough>, String> {
    let rec = match open_recording_with(path, opts) {
        Ok(r) => r,
        Err(e) => {
            note("recording refused", 1);
            if std::env::var_os("STEREOSERVO_FUZZ_VERBOSE").is_some() {
                eprintln!("refused: {e}");
            }
            one_line("open_recording error", &e.to_string())?;
            return Ok(None);
        }
    };
    note("recording opened", 1);
    let limits = rec.limits();
    let (w, h) = (rec.meta().image_width, rec.meta().image_height);
    let announced = rec.frame_count();
    let (mut frames, mut events, mut truncated, mut decoded) = (0usize, 0usize, false, 0usize);
    for event in rec {
        events += 1;
        if truncated {
            return Err("an event after Truncated".into());
        }
        if events > announced.unwrap_or(0) + 100_000 {
            return Err(format!("more than {events} events"));
        }
        match event {
            RecordingEvent::Frame(pair) => {
                frames += 1;
                if !pair.t_s.is_finite() {
                    return Err(format!("frame {}: t_s {}", pair.frame, pair.t_s));
                }
                if pair.robot_mm.is_some_and(|r| !r.iter().all(|x| x.is_finite())) {
                    return Err(format!("frame {}: robot {:?}", pair.frame, pair.robot_mm));
                }
                for side in [&pair.left, &pair.right] {
                    match side {
                        Err(issue) => {
                            note("image issue", 1);
                            one_line("frame issue", &issue.0)?
                        }
                        Ok(img) => match decode_image(img, &limits) {
                            Ok(rgb) if (rgb.width(), rgb.height()) == (w, h) => {
                                decoded += 1;
                                note("image decoded", 1)
                            }
                            Ok(rgb) => {
                                return Err(format!(
                                    "decoded {}×{}, recording says {w}×{h}",
                                    rgb.width(),
                                    rgb.height()
                                ));
                            }
                            Err(issue) => {
                                note("image not decoded", 1);
                                one_line("decode issue", &issue.0)?
                            }
                        },
                    }
                }
            }
            RecordingEvent::Note(n) => {
                note("recording note", 1);
                one_line("note", &n)?
            }
            RecordingEvent::Truncated(t) => {
                note("recording truncated", 1);
                one_line("truncated", &t)?;
                truncated = true;
            }
        }
    }
    if let Some(n) = announced
        && n != frames
    {
        return Err(format!("frame_count said {n}, {frames} frames came"));
    }
    Ok(Some(ReadThrough { frames, decoded }))
}

/// Runs the pipeline on a recording (no log writers): a clean recording error, or a
/// summary with one entry per frame, one-line skip reasons and every command within
/// the clamp. `Ok(true)`: it ran to its summary; `Ok(false)`: it refused the recording.
pub fn run_pipeline_on(path: &Path, stages: StageConfigs) -> Result<bool, String> {
    let max_step = stages.control.max_step_mm;
    match process_recording(path, stages, false, Vec::new(), None) {
        Ok(report) => {
            let s = &report.summary;
            note("pipeline runs", 1);
            note("pipeline frames used", s.frames_used as u64);
            note(
                "pipeline commands",
                s.frames.iter().filter(|f| f.command_robot_mm.is_some()).count() as u64,
            );
            if s.frames.len() != s.frames_total {
                return Err(format!(
                    "{} frame entries for {} frames",
                    s.frames.len(),
                    s.frames_total
                ));
            }
            for f in &s.frames {
                if let Some(reason) = &f.skipped {
                    one_line("skip reason", reason)?;
                }
                if let Some(c) = f.command_robot_mm {
                    check_command(&c, max_step).map_err(|e| format!("frame {}: {e}", f.frame))?;
                }
            }
            for n in &report.notes {
                one_line("run note", n)?;
            }
            if let Some(t) = &report.truncated {
                one_line("run truncated", t)?;
            }
            Ok(true)
        }
        Err(e @ (ProcessError::Recording(_) | ProcessError::Markers { .. })) => {
            note("pipeline refused the recording", 1);
            one_line("process error", &e.to_string()).map(|()| false)
        }
        Err(e @ ProcessError::Pipeline(_)) => Err(format!("pipeline failed: {e}")),
    }
}

/// A command is finite and no longer than the clamp (to rounding).
pub fn check_command(c: &[f64; 3], max_step_mm: f64) -> Result<(), String> {
    let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    if !c.iter().all(|x| x.is_finite()) || n > max_step_mm * (1.0 + 1e-9) {
        return Err(format!("command {c:?} (length {n}) over the clamp {max_step_mm} mm"));
    }
    Ok(())
}

/// Runs the command line: exit 0, or exit 2 with exactly one line on stderr, within
/// `timeout`.
pub fn run_cli<I, S>(args: I, timeout: Duration) -> Result<(), String>
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    run_cli_allowing(args, timeout, &[]).map(|_| ())
}

/// [`run_cli`], where the exit codes `also` are fine too (with anything on stderr);
/// returns the exit code.
pub fn run_cli_allowing<I, S>(args: I, timeout: Duration, also: &[i32]) -> Result<i32, String>
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let mut child = Command::new(env!("CARGO_BIN_EXE_stereoservo"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot run the command line: {e}"))?;
    let mut stderr = child.stderr.take().expect("piped");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stderr, &mut s);
        s
    });
    let start = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if start.elapsed() > timeout => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!("command line still running after {timeout:?}"));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => return Err(format!("wait: {e}")),
        }
    };
    let err = reader.join().unwrap_or_default();
    note("command line runs", 1);
    match status.code() {
        Some(0) => Ok(0),
        Some(c) if also.contains(&c) => Ok(c),
        Some(2) => {
            note("command line exit 2", 1);
            let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
            if lines.len() == 1 {
                Ok(2)
            } else {
                Err(format!("exit 2 with {} lines on stderr: {err:?}", lines.len()))
            }
        }
        code => Err(format!("command line exit {code:?} ({status}): {err:?}")),
    }
}
