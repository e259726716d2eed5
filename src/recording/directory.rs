//! The directory form: `recording.json`, `frames.csv`, `left/`, `right/`, `truth.json`.

use std::collections::HashSet;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Component, Path, PathBuf};

use nalgebra::Vector3;

use super::{
    CompressedFormat, EncodedFrame, EncodedImage, FrameEntry, FrameIssue, FrameRow, ImageRef, Limits, RawPair,
    RecordingError, RecordingEvent, RecordingMeta, Truth,
};
use crate::rig::Side;

/// The header line of `frames.csv`, exactly.
pub(crate) const CSV_HEADER: [&str; 7] = [
    "frame",
    "t_s",
    "left",
    "right",
    "robot_x_mm",
    "robot_y_mm",
    "robot_z_mm",
];

/// Opens a directory recording: metadata, optional truth, and the frame iterator.
pub(crate) fn open(dir: &Path) -> Result<(RecordingMeta, Option<Truth>, DirFrames), RecordingError> {
    let meta_path = dir.join("recording.json");
    let text = fs::read_to_string(&meta_path).map_err(|e| RecordingError::io("cannot read", &meta_path, e))?;
    let meta = RecordingMeta::from_json(&text, &meta_path)?;
    let rows = read_frames_csv(&dir.join("frames.csv"))?;
    let truth_path = dir.join("truth.json");
    // The estimator never needs the truth: a truth.json that does not read is reported
    // and the recording is processed without it.
    let mut notes = Vec::new();
    let truth = match truth_path.exists().then(|| Truth::read(&truth_path)) {
        Some(Ok(t)) => Some(t),
        Some(Err(e)) => {
            notes.push(format!("{e}; processed without ground truth"));
            None
        }
        None => None,
    };
    let root = fs::canonicalize(dir).map_err(|e| RecordingError::io("cannot open", dir, e))?;
    let frames = DirFrames {
        notes: notes.into_iter(),
        root,
        frames: rows.iter().filter(|r| !matches!(r, FrameRow::Unnumbered(_))).count(),
        rows: rows.into_iter(),
        limits: meta.limits(),
    };
    Ok((meta, truth, frames))
}

fn csv_err(path: &Path, line: u64, message: impl Into<String>) -> RecordingError {
    RecordingError::Csv {
        path: path.to_path_buf(),
        line,
        message: message.into(),
    }
}

fn from_csv_error(path: &Path, e: csv::Error) -> RecordingError {
    if let csv::ErrorKind::UnequalLengths {
        pos: Some(pos),
        expected_len,
        len,
    } = e.kind()
    {
        return csv_err(
            path,
            pos.line(),
            format!("a row of {len} cells, expected {expected_len} (one per header column)"),
        );
    }
    match e.position() {
        Some(p) => csv_err(path, p.line(), e.to_string()),
        None => match e.into_kind() {
            csv::ErrorKind::Io(io) => RecordingError::io("cannot read", path, io),
            other => RecordingError::invalid(path, format!("{other:?}")),
        },
    }
}

/// Reads `frames.csv`. A file that is not a list of frames at all (unreadable, a header
/// other than the spec's, a row with the wrong number of cells) is an error naming its
/// line. A row that reads as CSV but cannot be used is reported and skipped, never fatal
/// (the data contract): a bad frame number is a [`FrameRow::Unnumbered`] note, and a
/// frame number out of order or taken, a `t_s` that is not a number or goes back, or a
/// robot cell that is not a finite number is a [`FrameRow::Skipped`] frame with the
/// reason. Order is checked against the rows that kept their number, so one bad row does
/// not make its successors bad. Empty robot cells are not bad (that row's `robot_mm` is
/// `None`).
pub fn read_frames_csv(path: &Path) -> Result<Vec<FrameRow>, RecordingError> {
    let file = File::open(path).map_err(|e| RecordingError::io("cannot read", path, e))?;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(std::io::BufReader::new(file));
    let header = reader.headers().map_err(|e| from_csv_error(path, e))?.clone();
    if header.iter().ne(CSV_HEADER.iter().copied()) {
        return Err(csv_err(
            path,
            1,
            format!(
                "header is {:?}, expected {:?}",
                header.iter().collect::<Vec<_>>().join(","),
                CSV_HEADER.join(",")
            ),
        ));
    }
    let mut order = RowOrder::default();
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| from_csv_error(path, e))?;
        let line = record.position().map_or(0, |p| p.line());
        rows.push(order.row(path, &record, line));
    }
    Ok(rows)
}

/// What the rows read so far fix: the frame numbers taken and the last usable time.
#[derive(Default)]
struct RowOrder {
    taken: HashSet<u64>,
    last_frame: Option<u64>,
    /// The last usable row's `t_s`, and its cell as written.
    last_t: Option<(f64, String)>,
}

impl RowOrder {
    /// One row, checked cell by cell; the first fault found is the reason.
    fn row(&mut self, path: &Path, record: &csv::StringRecord, line: u64) -> FrameRow {
        let cell = |i: usize| record.get(i).unwrap_or("");
        let Ok(frame) = cell(0).parse::<u64>() else {
            return FrameRow::Unnumbered(format!(
                "{} line {line}: frame {:?} is not a whole number; the row is left out",
                path.display(),
                cell(0)
            ));
        };
        let t_text = cell(1);
        let t_read = t_text.parse::<f64>().ok();
        let prev_t = self.last_t.as_ref().map_or(0.0, |t| t.0);
        let skip = |reason: String| FrameRow::Skipped {
            frame,
            t_s: t_read.filter(|t| t.is_finite() && *t >= prev_t).unwrap_or(prev_t),
            reason,
        };
        if self.taken.contains(&frame) {
            return skip(format!("duplicate frame number {frame} (line {line})"));
        }
        if let Some(last) = self.last_frame.filter(|&last| frame < last) {
            return skip(format!("frame {frame} out of order (after {last}, line {line})"));
        }
        self.taken.insert(frame);
        self.last_frame = Some(frame);
        let t_s = match t_read {
            None => return skip(format!("t_s {t_text:?} is not a number (line {line})")),
            Some(t) if !t.is_finite() => return skip(format!("t_s {t_text:?} is not a finite number (line {line})")),
            Some(t) => t,
        };
        if let Some((prev, prev_text)) = &self.last_t
            && t_s < *prev
        {
            return skip(format!(
                "t_s {t_text} before the previous row's {prev_text} (line {line})"
            ));
        }
        self.last_t = Some((t_s, t_text.to_string()));
        let mut xyz = [None; 3];
        for (k, slot) in xyz.iter_mut().enumerate() {
            let text = cell(4 + k);
            if text.is_empty() {
                continue;
            }
            let axis = CSV_HEADER[4 + k].trim_start_matches("robot_");
            match text.parse::<f64>() {
                Ok(v) if v.is_finite() => *slot = Some(v),
                Ok(_) => return skip(format!("non-finite robot reading {axis} {text:?} (line {line})")),
                Err(_) => return skip(format!("robot reading {axis} {text:?} is not a number (line {line})")),
            }
        }
        let robot_mm = match xyz {
            [Some(x), Some(y), Some(z)] => Some(Vector3::new(x, y, z)),
            _ => None,
        };
        FrameRow::Frame(FrameEntry {
            frame,
            t_s,
            robot_mm,
            left: ImageRef(cell(2).to_string()),
            right: ImageRef(cell(3).to_string()),
        })
    }
}

/// The frames of a directory recording; images are read when their frame is reached.
pub(crate) struct DirFrames {
    notes: std::vec::IntoIter<String>,
    root: PathBuf,
    rows: std::vec::IntoIter<FrameRow>,
    frames: usize,
    limits: Limits,
}

impl DirFrames {
    /// The number of frames (rows with a frame number, skipped ones included).
    pub(crate) fn len(&self) -> usize {
        self.frames
    }
}

impl Iterator for DirFrames {
    type Item = RecordingEvent;

    fn next(&mut self) -> Option<RecordingEvent> {
        if let Some(note) = self.notes.next() {
            return Some(RecordingEvent::Note(note));
        }
        Some(match self.rows.next()? {
            FrameRow::Frame(row) => RecordingEvent::Frame(RawPair {
                frame: row.frame,
                t_s: row.t_s,
                robot_mm: row.robot_mm,
                left: load_image(&self.root, Side::Left, &row.left, &self.limits),
                right: load_image(&self.root, Side::Right, &row.right, &self.limits),
            }),
            // The row's images are not read: the reason is both sides' issue, so the
            // frame is skipped with it.
            FrameRow::Skipped { frame, t_s, reason } => RecordingEvent::Frame(RawPair {
                frame,
                t_s,
                robot_mm: None,
                left: Err(FrameIssue::new(reason.clone())),
                right: Err(FrameIssue::new(reason)),
            }),
            FrameRow::Unnumbered(note) => RecordingEvent::Note(note),
        })
    }
}

/// Resolves a `frames.csv` path inside the (canonical) recording root, refusing
/// absolute paths, `..` components and symlinks that lead outside.
fn resolve(root: &Path, rel: &str) -> Result<PathBuf, String> {
    if rel.is_empty() {
        return Err("no path given".into());
    }
    let p = Path::new(rel);
    if p.is_absolute()
        || rel.starts_with('/')
        || rel.starts_with('\\')
        || p.components()
            .any(|c| matches!(c, Component::RootDir | Component::Prefix(_)))
    {
        return Err("absolute path refused (paths must be relative to the recording)".into());
    }
    if p.components().any(|c| c == Component::ParentDir) || rel.split(['/', '\\']).any(|s| s == "..") {
        return Err("path with '..' refused (it may leave the recording folder)".into());
    }
    let canon = fs::canonicalize(root.join(p)).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => "missing file".to_string(),
        _ => format!("cannot open: {e}"),
    })?;
    if !canon.starts_with(root) {
        return Err("refused: a symlink leads outside the recording folder".into());
    }
    Ok(canon)
}

fn load_image(root: &Path, side: Side, rel: &ImageRef, limits: &Limits) -> Result<EncodedImage, FrameIssue> {
    let source = format!("{} image {}", side.name(), crate::codec::one_line(&rel.0));
    let issue = |why: String| FrameIssue(format!("{source}: {why}"));
    let path = resolve(root, &rel.0).map_err(issue)?;
    let md = fs::metadata(&path).map_err(|e| issue(format!("cannot open: {e}")))?;
    if !md.is_file() {
        return Err(issue("not a regular file".into()));
    }
    if md.len() > limits.max_file_bytes {
        return Err(issue(format!(
            "file of {} bytes exceeds limit {}",
            md.len(),
            limits.max_file_bytes
        )));
    }
    let bytes = fs::read(&path).map_err(|e| issue(format!("cannot read: {e}")))?;
    let format = CompressedFormat::sniff(&bytes).ok_or_else(|| issue("not a PNG or JPEG file".into()))?;
    Ok(EncodedImage::Compressed { format, bytes, source })
}

/// Writes a recording in the directory form, frame by frame. `recording.json` and the
/// `frames.csv` header are written at creation, so a run cut short still leaves a
/// readable recording of the frames written so far.
pub struct DirectoryWriter {
    dir: PathBuf,
    csv: csv::Writer<BufWriter<File>>,
    last: Option<(u64, f64)>,
    frames: usize,
}

impl DirectoryWriter {
    /// Creates the recording directory (and `left/`, `right/`) and writes
    /// `recording.json`. Refuses a directory that already holds a recording.
    pub fn create(dir: &Path, meta: &RecordingMeta) -> Result<Self, RecordingError> {
        meta.validate(dir)?;
        for name in ["recording.json", "frames.csv"] {
            if dir.join(name).exists() {
                return Err(RecordingError::write(
                    dir,
                    format!("already holds a recording ({name} exists)"),
                ));
            }
        }
        for sub in [dir.to_path_buf(), dir.join("left"), dir.join("right")] {
            fs::create_dir_all(&sub).map_err(|e| RecordingError::io("cannot create", &sub, e))?;
        }
        let meta_path = dir.join("recording.json");
        fs::write(&meta_path, meta.to_json() + "\n").map_err(|e| RecordingError::io("cannot write", &meta_path, e))?;
        let csv_path = dir.join("frames.csv");
        let file = File::create(&csv_path).map_err(|e| RecordingError::io("cannot create", &csv_path, e))?;
        let mut csv = csv::Writer::from_writer(BufWriter::new(file));
        csv.write_record(CSV_HEADER)
            .map_err(|e| RecordingError::write(&csv_path, e.to_string()))?;
        Ok(DirectoryWriter {
            dir: dir.to_path_buf(),
            csv,
            last: None,
            frames: 0,
        })
    }

    /// The number of frames written so far.
    pub fn frames_written(&self) -> usize {
        self.frames
    }

    /// Writes one frame: the two encoded images (`ext` "png", "jpg" or "jpeg", which must
    /// match the bytes) as `left/NNNNNN.ext` and `right/NNNNNN.ext`, and its
    /// `frames.csv` row. Frame numbers must increase and times must not go back.
    pub fn write_frame(&mut self, f: &EncodedFrame<'_>) -> Result<(), RecordingError> {
        let (frame, t_s, robot_mm) = (f.frame, f.t_s, f.robot_mm);
        check_order(&self.dir, self.last, frame, t_s)?;
        let mut rels = Vec::with_capacity(2);
        for (side, bytes, ext) in [(Side::Left, f.left, f.left_ext), (Side::Right, f.right, f.right_ext)] {
            let format = check_encoded(&self.dir, side, bytes, ext)?;
            let rel = format!("{}/{frame:06}.{}", side.name(), format.extension());
            let path = self.dir.join(&rel);
            fs::write(&path, bytes).map_err(|e| RecordingError::io("cannot write", &path, e))?;
            rels.push(rel);
        }
        let robot: [String; 3] = match robot_mm {
            Some(r) => [r.x.to_string(), r.y.to_string(), r.z.to_string()],
            None => Default::default(),
        };
        let csv_path = self.dir.join("frames.csv");
        self.csv
            .write_record([
                frame.to_string().as_str(),
                &t_s.to_string(),
                &rels[0],
                &rels[1],
                &robot[0],
                &robot[1],
                &robot[2],
            ])
            .and_then(|_| self.csv.flush().map_err(csv::Error::from))
            .map_err(|e| RecordingError::write(&csv_path, e.to_string()))?;
        self.last = Some((frame, t_s));
        self.frames += 1;
        Ok(())
    }

    /// Like [`write_frame`](Self::write_frame) for decoded images, stored as PNG.
    pub fn write_frame_rgb(
        &mut self,
        frame: u64,
        t_s: f64,
        robot_mm: Option<Vector3<f64>>,
        left: &image::RgbImage,
        right: &image::RgbImage,
    ) -> Result<(), RecordingError> {
        let l = super::encode_png(left).map_err(|e| RecordingError::write(&self.dir, e.to_string()))?;
        let r = super::encode_png(right).map_err(|e| RecordingError::write(&self.dir, e.to_string()))?;
        self.write_frame(&EncodedFrame {
            frame,
            t_s,
            robot_mm,
            left: &l,
            left_ext: "png",
            right: &r,
            right_ext: "png",
        })
    }

    /// Writes one frame as read from another recording: compressed images as they are,
    /// raw ones encoded as PNG.
    pub fn write_encoded(
        &mut self,
        frame: u64,
        t_s: f64,
        robot_mm: Option<Vector3<f64>>,
        left: &EncodedImage,
        right: &EncodedImage,
    ) -> Result<(), RecordingError> {
        let l = self.bytes_of(left)?;
        let r = self.bytes_of(right)?;
        self.write_frame(&EncodedFrame {
            frame,
            t_s,
            robot_mm,
            left: &l.0,
            left_ext: l.1,
            right: &r.0,
            right_ext: r.1,
        })
    }

    fn bytes_of(&self, image: &EncodedImage) -> Result<(Vec<u8>, &'static str), RecordingError> {
        match image {
            EncodedImage::Compressed { format, bytes, .. } => Ok((bytes.clone(), format.extension())),
            EncodedImage::Rgb8 { .. } => {
                let fail = |e: &dyn std::fmt::Display| RecordingError::write(&self.dir, e.to_string());
                let img = super::decode_image(image, &Limits::default()).map_err(|e| fail(&e))?;
                let png = super::encode_png(&img).map_err(|e| fail(&e))?;
                Ok((png, "png"))
            }
        }
    }

    /// Flushes `frames.csv` and writes `truth.json` when given. Returns the directory.
    pub fn finish(mut self, truth: Option<&Truth>) -> Result<PathBuf, RecordingError> {
        let csv_path = self.dir.join("frames.csv");
        self.csv
            .flush()
            .map_err(|e| RecordingError::io("cannot write", &csv_path, e))?;
        if let Some(truth) = truth {
            let path = self.dir.join("truth.json");
            let mut f = File::create(&path).map_err(|e| RecordingError::io("cannot create", &path, e))?;
            writeln!(f, "{}", truth.to_json()).map_err(|e| RecordingError::io("cannot write", &path, e))?;
        }
        Ok(self.dir)
    }
}

/// Frame numbers strictly increasing, times finite, non-negative and not going back.
pub(crate) fn check_order(out: &Path, last: Option<(u64, f64)>, frame: u64, t_s: f64) -> Result<(), RecordingError> {
    if !(t_s.is_finite() && t_s >= 0.0) {
        return Err(RecordingError::write(
            out,
            format!("frame {frame}: t_s {t_s} is not a time ≥ 0"),
        ));
    }
    if let Some((f, t)) = last {
        if frame <= f {
            return Err(RecordingError::write(
                out,
                format!("frame number {frame} is not after {f}"),
            ));
        }
        if t_s < t {
            return Err(RecordingError::write(
                out,
                format!("frame {frame}: t_s {t_s} is before the previous frame's {t}"),
            ));
        }
    }
    Ok(())
}

/// The extension is png/jpg/jpeg and the bytes are of that format.
pub(crate) fn check_encoded(
    out: &Path,
    side: Side,
    bytes: &[u8],
    ext: &str,
) -> Result<CompressedFormat, RecordingError> {
    let format = CompressedFormat::from_extension(ext).ok_or_else(|| {
        RecordingError::write(
            out,
            format!("{} image: extension {ext:?} is not png or jpg", side.name()),
        )
    })?;
    if CompressedFormat::sniff(bytes) != Some(format) {
        return Err(RecordingError::write(
            out,
            format!(
                "{} image: the bytes are not a {} file",
                side.name(),
                format.ros_format()
            ),
        ));
    }
    Ok(format)
}
