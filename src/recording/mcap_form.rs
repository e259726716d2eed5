//! The MCAP form: ROS 2 messages (CDR) on `/stereo/{left,right}/image_raw[/compressed]`
//! and `/robot/end_effector`, and a `stereo-recording` metadata record.
//!
//! Reading streams the file twice. Opening reads it through once, keeping only the small
//! records, the robot readings and each image's header stamp, and pairs left and right
//! frames by header stamp (nearest, within half a frame period); iterating reads it again
//! and decodes each image as it comes, yielding the frames in stamp order, numbered from
//! 0, and holding only the images of frames not yet complete. A file cut short yields every message before the cut and
//! then a [`RecordingEvent::Truncated`]. The truth of a synthetic recording travels as an
//! MCAP attachment named `truth.json`.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fs::File;
use std::io::{BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};

use image::RgbImage;
use mcap::records::{MessageHeader, Metadata, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use nalgebra::{Matrix3, Vector3};

use super::directory::{check_encoded, check_order};
use super::ros2::{self, Bytes, CompressedHead, CompressedImage, Header, Image, ImageHead, Point, PointStamped, Time};
use super::{
    CompressedFormat, EncodedFrame, EncodedImage, FORMAT_V1, FrameIssue, Markers, RawPair, RecordingError, RecordingEvent,
    RecordingMeta, Truth,
};
use crate::rig::Side;

/// The metadata record's name.
pub const METADATA_NAME: &str = "stereo-recording";
/// The attachment that carries `truth.json`.
pub const TRUTH_ATTACHMENT: &str = "truth.json";
/// Topic of the robot's end-effector position.
pub const ROBOT_TOPIC: &str = "/robot/end_effector";

fn image_topic(side: Side, compressed: bool) -> String {
    format!(
        "/stereo/{}/image_raw{}",
        side.name(),
        if compressed { "/compressed" } else { "" }
    )
}

// ---------------------------------------------------------------------------------------
// Reading

/// One image message, decoded when its frame is about to be yielded.
enum ImgContent {
    Compressed { format: String, data: Vec<u8> },
    Raw(Image),
    Bad(String),
}

struct ImgMsg {
    stamp_ns: i64,
    topic: String,
    content: ImgContent,
}

/// What the index pass keeps of an image message: where it is, its stamp, and why it
/// cannot be used, if so — not its pixels.
struct ImgRec {
    /// Its index among all the file's message records, in file order.
    index: usize,
    stamp_ns: i64,
    topic: String,
    compressed: bool,
    bad: Option<String>,
}

/// A left–right pairing decided at open.
struct Paired {
    stamp_ns: i64,
    left: Result<ImgRec, FrameIssue>,
    right: Result<ImgRec, FrameIssue>,
    robot: Option<(i64, Vector3<f64>)>,
}

/// One side of a frame still to be yielded.
enum Slot {
    Issue(FrameIssue),
    /// Its message is further on in the file.
    Waiting(ImgRec),
    Ready(ImgMsg),
    Taken,
}

struct PlannedFrame {
    stamp_ns: i64,
    sides: [Slot; 2],
    robot: Option<(i64, Vector3<f64>)>,
}

/// Size of each read from the file.
const READ_SIZE: usize = 256 * 1024;

/// Streams the records of an MCAP file (chunks flattened), reading it in pieces.
struct Scanner {
    file: File,
    reader: LinearReader,
}

impl Scanner {
    fn new(file: File) -> Self {
        let options = LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true);
        Scanner {
            file,
            reader: LinearReader::new_with_options(options),
        }
    }

    /// Hands the next record to `f`; `None` at the end of the file, `Err` when the file
    /// is cut or damaged there.
    fn next_with<T>(&mut self, f: impl FnOnce(Record<'_>) -> T) -> Option<Result<T, String>> {
        loop {
            match self.reader.next_event()? {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let buf = self.reader.insert(need.max(READ_SIZE));
                    let n = loop {
                        match self.file.read(buf) {
                            Ok(n) => break n,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                            Err(e) => return Some(Err(format!("read error: {e}"))),
                        }
                    };
                    self.reader.notify_read(n);
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    return Some(mcap::parse_record(opcode, data).map(f).map_err(|e| e.to_string()));
                }
                Err(e) => return Some(Err(e.to_string())),
            }
        }
    }
}

/// The frames of an MCAP recording: paired at open from an index pass, their images
/// read in a second pass as they are yielded (holding only frames not yet complete).
pub(crate) struct McapFrames {
    notes: std::vec::IntoIter<String>,
    frames: Vec<PlannedFrame>,
    next: usize,
    /// Where each awaited message goes: message index → (frame, side, compressed).
    wanted: HashMap<usize, (usize, usize, bool)>,
    /// The second pass; `None` before it is needed, or when it is over.
    scanner: Option<Scanner>,
    file: Option<File>,
    messages_seen: usize,
    first_ns: i64,
    truncated: Option<String>,
}

impl McapFrames {
    pub(crate) fn len(&self) -> usize {
        self.frames.len() - self.next
    }

    /// Frames not yet yielded that hold an image read from the file.
    #[cfg(test)]
    pub(crate) fn buffered(&self) -> usize {
        let read = |s: &Slot| matches!(s, Slot::Ready(m) if !matches!(m.content, ImgContent::Bad(_)));
        self.frames[self.next..]
            .iter()
            .filter(|f| f.sides.iter().any(read))
            .count()
    }

    fn waiting(&self, i: usize) -> bool {
        self.frames[i].sides.iter().any(|s| matches!(s, Slot::Waiting(_)))
    }

    /// Reads on until frame `i` has both its images (or the file gives out).
    fn fill(&mut self, i: usize) {
        while self.waiting(i) {
            if self.scanner.is_none() {
                let started = self.file.take().map(|mut f| f.rewind().map(|_| f));
                match started {
                    Some(Ok(f)) => self.scanner = Some(Scanner::new(f)),
                    Some(Err(e)) => return self.give_up(&format!("cannot read the file again: {e}")),
                    None => return self.give_up("the file ended before it"),
                }
            }
            let Some(scanner) = self.scanner.as_mut() else { return };
            let wanted = &self.wanted;
            let seen = &mut self.messages_seen;
            let got = scanner.next_with(|record| {
                let Record::Message { data, .. } = record else {
                    return None;
                };
                let index = *seen;
                *seen += 1;
                let &(frame, side, compressed) = wanted.get(&index)?;
                let content = if compressed {
                    match ros2::decode::<CompressedImage>(&data) {
                        Ok(m) => ImgContent::Compressed {
                            format: m.format,
                            data: m.data.0,
                        },
                        Err(e) => ImgContent::Bad(e),
                    }
                } else {
                    match ros2::decode::<Image>(&data) {
                        Ok(m) => ImgContent::Raw(m),
                        Err(e) => ImgContent::Bad(e),
                    }
                };
                Some((index, frame, side, content))
            });
            match got {
                Some(Ok(None)) => {}
                Some(Ok(Some((index, frame, side, content)))) => {
                    self.wanted.remove(&index);
                    let slot = &mut self.frames[frame].sides[side];
                    if let Slot::Waiting(rec) = std::mem::replace(slot, Slot::Taken) {
                        *slot = Slot::Ready(ImgMsg {
                            stamp_ns: rec.stamp_ns,
                            topic: rec.topic,
                            content,
                        });
                    }
                }
                Some(Err(e)) => return self.give_up(&format!("the file reads differently now: {e}")),
                None => return self.give_up("the file ended before it"),
            }
        }
    }

    /// The file no longer gives the awaited messages (changed since it was opened).
    fn give_up(&mut self, why: &str) {
        self.scanner = None;
        self.wanted.clear();
        for f in &mut self.frames[self.next..] {
            for slot in &mut f.sides {
                if let Slot::Waiting(rec) = slot {
                    *slot = Slot::Issue(FrameIssue(format!(
                        "image {} (message {}) could not be read: {why}",
                        rec.topic, rec.index
                    )));
                }
            }
        }
    }
}

impl Iterator for McapFrames {
    type Item = RecordingEvent;

    fn next(&mut self) -> Option<RecordingEvent> {
        if let Some(note) = self.notes.next() {
            return Some(RecordingEvent::Note(note));
        }
        if self.next < self.frames.len() {
            let i = self.next;
            self.fill(i);
            self.next += 1;
            if self.next == self.frames.len() {
                self.scanner = None;
                self.file = None;
            }
            let f = &mut self.frames[i];
            let t_s = (f.stamp_ns - self.first_ns) as f64 / 1e9;
            let first_ns = self.first_ns;
            let [left, right] = std::mem::replace(&mut f.sides, [Slot::Taken, Slot::Taken]);
            let side = |side: Side, slot: Slot| match slot {
                Slot::Issue(issue) => Err(issue),
                Slot::Ready(m) => {
                    let t = (m.stamp_ns - first_ns) as f64 / 1e9;
                    to_encoded(side, m, t)
                }
                Slot::Waiting(_) | Slot::Taken => Err(FrameIssue::new("image not read")),
            };
            return Some(RecordingEvent::Frame(RawPair {
                frame: i as u64,
                t_s,
                robot_mm: f.robot.map(|(_, p)| p),
                left: side(Side::Left, left),
                right: side(Side::Right, right),
            }));
        }
        self.truncated.take().map(RecordingEvent::Truncated)
    }
}

/// Turns a stored message into the image the pipeline gets (bgr8 swapped, rows packed).
fn to_encoded(side: Side, m: ImgMsg, t_s: f64) -> Result<EncodedImage, FrameIssue> {
    let source = format!("{} image {} at t = {t_s:.3} s", side.name(), m.topic);
    let issue = |why: String| FrameIssue(format!("{source}: {why}"));
    match m.content {
        ImgContent::Bad(why) => Err(issue(why)),
        ImgContent::Compressed { format, data } => {
            let fmt = CompressedFormat::sniff(&data).ok_or_else(|| {
                issue(format!(
                    "compressed format \"{format}\" not supported (png or jpeg only), or the data is corrupt"
                ))
            })?;
            Ok(EncodedImage::Compressed {
                format: fmt,
                bytes: data,
                source,
            })
        }
        ImgContent::Raw(img) => {
            let enc = img.encoding.to_ascii_lowercase();
            let bgr = match enc.as_str() {
                "rgb8" => false,
                "bgr8" => true,
                _ => {
                    return Err(issue(format!(
                        "{} image encoding not supported (rgb8 or bgr8 only)",
                        img.encoding
                    )));
                }
            };
            let (w, h) = (img.width as usize, img.height as usize);
            let row = w * 3;
            let step = img.step as usize;
            let needed = if h == 0 { 0 } else { step * (h - 1) + row };
            if w == 0 || h == 0 || step < row || img.data.0.len() < needed {
                return Err(issue(format!(
                    "raw image {w}×{h} step {step} does not fit its {} bytes of data",
                    img.data.0.len()
                )));
            }
            let mut pixels = if step == row {
                // Rows already packed: keep the decoded buffer rather than copy it.
                let mut data = img.data.0;
                data.truncate(row * h);
                data
            } else {
                let mut pixels = Vec::with_capacity(row * h);
                for y in 0..h {
                    pixels.extend_from_slice(&img.data.0[y * step..y * step + row]);
                }
                pixels
            };
            if bgr {
                for px in pixels.chunks_exact_mut(3) {
                    px.swap(0, 2);
                }
            }
            Ok(EncodedImage::Rgb8 {
                width: img.width,
                height: img.height,
                pixels,
                source,
            })
        }
    }
}

fn meta_from_map(map: &BTreeMap<String, String>, path: &Path) -> Result<RecordingMeta, RecordingError> {
    let bad = |m: String| RecordingError::invalid(path, format!("metadata \"{METADATA_NAME}\": {m}"));
    let get = |k: &str| map.get(k).map(|s| s.trim());
    let format = get("format").ok_or_else(|| bad("no format".into()))?;
    if format != FORMAT_V1 {
        return Err(bad(format!("format is \"{format}\", expected \"{FORMAT_V1}\"")));
    }
    let fps = match get("fps") {
        Some(s) => s.parse().map_err(|_| bad(format!("fps \"{s}\" is not a number")))?,
        None => super::FRAME_RATE_HZ,
    };
    let dim = |k: &str| -> Result<u32, RecordingError> {
        let s = get(k).ok_or_else(|| bad(format!("no {k}")))?;
        s.parse().map_err(|_| bad(format!("{k} \"{s}\" is not a whole number")))
    };
    let rig_from_robot = match get("rig_from_robot") {
        None | Some("") => Matrix3::identity(),
        Some(s) if s.starts_with('[') => {
            let m: [[f64; 3]; 3] = serde_json::from_str(s).map_err(|e| bad(format!("rig_from_robot: {e}")))?;
            Matrix3::from_fn(|i, j| m[i][j])
        }
        Some(s) => {
            let v: Vec<f64> = s
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| bad(format!("rig_from_robot \"{s}\" is not nine numbers")))?;
            if v.len() != 9 {
                return Err(bad(format!("rig_from_robot has {} numbers, not nine", v.len())));
            }
            Matrix3::from_row_slice(&v)
        }
    };
    let mut markers = match get("markers") {
        Some(s) => serde_json::from_str::<Markers>(s).map_err(|e| bad(format!("markers: {e}")))?,
        None => Markers::default(),
    };
    if let Some(s) = get("markers.end_effector") {
        markers.end_effector = s.to_string();
    }
    if let Some(s) = get("markers.target") {
        markers.target = s.to_string();
    }
    let meta = RecordingMeta {
        fps,
        image_width: dim("image_width")?,
        image_height: dim("image_height")?,
        rig_from_robot,
        markers,
    };
    meta.validate(path)?;
    Ok(meta)
}

fn meta_to_map(meta: &RecordingMeta) -> BTreeMap<String, String> {
    let r = &meta.rig_from_robot;
    let rig: Vec<String> = (0..9).map(|k| r[(k / 3, k % 3)].to_string()).collect();
    BTreeMap::from([
        ("format".to_string(), FORMAT_V1.to_string()),
        ("fps".to_string(), meta.fps.to_string()),
        ("image_width".to_string(), meta.image_width.to_string()),
        ("image_height".to_string(), meta.image_height.to_string()),
        ("rig_from_robot".to_string(), rig.join(",")),
        ("markers.end_effector".to_string(), meta.markers.end_effector.clone()),
        ("markers.target".to_string(), meta.markers.target.clone()),
    ])
}

struct ChannelInfo {
    topic: String,
    schema: String,
    encoding: String,
}

#[derive(Clone, Copy, PartialEq)]
enum Role {
    Image(Side),
    Robot,
}

fn role_of(topic: &str) -> Option<Role> {
    match topic {
        "/stereo/left/image_raw" | "/stereo/left/image_raw/compressed" => Some(Role::Image(Side::Left)),
        "/stereo/right/image_raw" | "/stereo/right/image_raw/compressed" => Some(Role::Image(Side::Right)),
        ROBOT_TOPIC => Some(Role::Robot),
        _ => None,
    }
}

/// Opens an MCAP recording: metadata, truth attachment, and the paired frames.
///
/// Reads the file once through, keeping only stamps, robot readings and the small
/// records; the images are read in a second pass while iterating.
pub(crate) fn open(path: &Path) -> Result<(RecordingMeta, Option<Truth>, McapFrames), RecordingError> {
    let mut file = File::open(path).map_err(|e| RecordingError::io("cannot read", path, e))?;
    let file_len = file
        .metadata()
        .map_err(|e| RecordingError::io("cannot read", path, e))?
        .len();
    let mut magic = [0u8; 8];
    let not_mcap = || RecordingError::invalid(path, "not an MCAP file (no MCAP magic at the start)");
    match file.read_exact(&mut magic[..mcap::MAGIC.len()]) {
        Ok(()) if magic[..mcap::MAGIC.len()] == *mcap::MAGIC => {}
        Ok(()) => return Err(not_mcap()),
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Err(not_mcap()),
        Err(e) => return Err(RecordingError::io("cannot read", path, e)),
    }
    file.rewind().map_err(|e| RecordingError::io("cannot read", path, e))?;
    let mut scanner = Scanner::new(file);
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, ChannelInfo> = HashMap::new();
    let mut meta_map = None;
    let mut truth = None;
    let mut images: [Vec<ImgRec>; 2] = [Vec::new(), Vec::new()];
    let mut robots: Vec<(i64, Vector3<f64>)> = Vec::new();
    let mut notes = Vec::new();
    let mut noted_channels = HashSet::new();
    let mut messages = 0usize;
    let mut last_log_ns = None;
    let mut data_end = false;
    let mut truncated = None;
    loop {
        let step = scanner.next_with(|record| -> Result<(), RecordingError> {
            match record {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, header.name);
                }
                Record::Channel(c) => {
                    let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                    channels.insert(
                        c.id,
                        ChannelInfo {
                            topic: c.topic,
                            schema,
                            encoding: c.message_encoding,
                        },
                    );
                }
                Record::Metadata(m) if m.name == METADATA_NAME => meta_map = Some(m.metadata),
                Record::Attachment { header, data, .. } if header.name == TRUTH_ATTACHMENT => {
                    let text = String::from_utf8_lossy(&data);
                    let where_ = path.join(TRUTH_ATTACHMENT);
                    truth = Some(Truth::from_json(&text, &where_)?);
                }
                Record::DataEnd(_) => data_end = true,
                Record::Message { header, data } => {
                    let index = messages;
                    messages += 1;
                    last_log_ns = Some(header.log_time);
                    let Some(ch) = channels.get(&header.channel_id) else {
                        return Ok(());
                    };
                    let Some(role) = role_of(&ch.topic) else {
                        return Ok(());
                    };
                    if !ch.encoding.eq_ignore_ascii_case("cdr") {
                        if noted_channels.insert(header.channel_id) {
                            notes.push(format!(
                                "{}: topic {} has message encoding \"{}\", not cdr; its messages are left out",
                                path.display(),
                                ch.topic,
                                ch.encoding
                            ));
                        }
                        return Ok(());
                    }
                    let log_ns = i64::try_from(header.log_time).unwrap_or(i64::MAX);
                    match role {
                        Role::Robot => match ros2::decode::<PointStamped>(&data) {
                            Ok(p) => {
                                let v = Vector3::new(p.point.x, p.point.y, p.point.z) * 1000.0;
                                if v.iter().all(|x| x.is_finite()) {
                                    robots.push((p.header.stamp.ns(), v));
                                } else {
                                    notes.push(format!(
                                        "{ROBOT_TOPIC} at stamp {:.3} s: position is not finite, left out",
                                        p.header.stamp.ns() as f64 / 1e9
                                    ));
                                }
                            }
                            Err(e) => notes.push(format!(
                                "{ROBOT_TOPIC} message logged at {:.3} s: {e}; left out",
                                log_ns as f64 / 1e9
                            )),
                        },
                        Role::Image(side) => {
                            let compressed = if ch.schema.is_empty() {
                                ch.topic.ends_with("/compressed")
                            } else {
                                ch.schema.contains("CompressedImage")
                            };
                            let head = if compressed {
                                ros2::decode::<CompressedHead>(&data).map(|m| m.header)
                            } else {
                                ros2::decode::<ImageHead>(&data).map(|m| m.header)
                            };
                            let (stamp_ns, bad) = match head {
                                Ok(h) => (h.stamp.ns(), None),
                                Err(e) => (log_ns, Some(e)),
                            };
                            images[side as usize].push(ImgRec {
                                index,
                                stamp_ns,
                                topic: ch.topic.clone(),
                                compressed,
                                bad,
                            });
                        }
                    }
                }
                _ => {}
            }
            Ok(())
        });
        match step {
            None => break,
            Some(Ok(r)) => r?,
            Some(Err(e)) => {
                let where_ = match last_log_ns {
                    Some(t) => format!("after {messages} messages (last logged at {:.3} s)", t as f64 / 1e9),
                    None => format!("after {messages} messages"),
                };
                let msg = format!(
                    "{} ({file_len} bytes): file cut or damaged {where_}: {e}",
                    path.display(),
                );
                if data_end {
                    notes.push(format!("{msg} (in the summary section; all messages were read)"));
                } else {
                    truncated = Some(msg);
                }
                break;
            }
        }
    }
    if truncated.is_none() && !data_end {
        truncated = Some(format!(
            "{}: file ends without its data-end record after {messages} messages (cut short?)",
            path.display()
        ));
    }
    let meta_map =
        meta_map.ok_or_else(|| RecordingError::invalid(path, format!("no \"{METADATA_NAME}\" metadata record")))?;
    let meta = meta_from_map(&meta_map, path)?;
    let [lefts, rights] = images;
    let paired = pair(lefts, rights, robots, meta.fps);
    let first_ns = paired.first().map_or(0, |f| f.stamp_ns);
    let mut wanted = HashMap::new();
    let frames = paired
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            let mut slot = |side: usize, r: Result<ImgRec, FrameIssue>| match r {
                Err(issue) => Slot::Issue(issue),
                Ok(rec) => match rec.bad {
                    Some(why) => Slot::Ready(ImgMsg {
                        stamp_ns: rec.stamp_ns,
                        topic: rec.topic,
                        content: ImgContent::Bad(why),
                    }),
                    None => {
                        wanted.insert(rec.index, (i, side, rec.compressed));
                        Slot::Waiting(rec)
                    }
                },
            };
            PlannedFrame {
                stamp_ns: p.stamp_ns,
                sides: [slot(0, p.left), slot(1, p.right)],
                robot: p.robot,
            }
        })
        .collect();
    Ok((
        meta,
        truth,
        McapFrames {
            notes: notes.into_iter(),
            frames,
            next: 0,
            wanted,
            scanner: None,
            file: Some(scanner.file),
            messages_seen: 0,
            first_ns,
            truncated,
        },
    ))
}

/// Pairs left and right images one-to-one by nearest stamp within half a frame period
/// (closest pairs first), keeps the unpaired ones as frames with an issue, sorts by stamp
/// and gives each frame the robot reading nearest to it (each reading goes to its
/// nearest frame; a frame that is nearest to several keeps the closest).
fn pair(mut lefts: Vec<ImgRec>, mut rights: Vec<ImgRec>, robots: Vec<(i64, Vector3<f64>)>, fps: f64) -> Vec<Paired> {
    lefts.sort_by_key(|m| m.stamp_ns);
    rights.sort_by_key(|m| m.stamp_ns);
    let tol = (1e9 / (2.0 * fps)).round() as i64;
    let mut candidates = Vec::new();
    for (i, l) in lefts.iter().enumerate() {
        let start = rights.partition_point(|r| r.stamp_ns < l.stamp_ns - tol);
        for (j, r) in rights.iter().enumerate().skip(start) {
            if r.stamp_ns > l.stamp_ns + tol {
                break;
            }
            candidates.push(((r.stamp_ns - l.stamp_ns).abs(), i, j));
        }
    }
    candidates.sort_unstable();
    let mut left_mate = vec![None; lefts.len()];
    let mut right_taken = vec![false; rights.len()];
    for (_, i, j) in candidates {
        if left_mate[i].is_none() && !right_taken[j] {
            left_mate[i] = Some(j);
            right_taken[j] = true;
        }
    }
    let mut rights: Vec<Option<ImgRec>> = rights.into_iter().map(Some).collect();
    let mut frames = Vec::with_capacity(lefts.len() + rights.len());
    for (l, mate) in lefts.into_iter().zip(left_mate) {
        let right = mate
            .and_then(|j| rights[j].take())
            .ok_or_else(|| FrameIssue::new("no right frame paired"));
        frames.push(Paired {
            stamp_ns: l.stamp_ns,
            left: Ok(l),
            right,
            robot: None,
        });
    }
    for r in rights.into_iter().flatten() {
        frames.push(Paired {
            stamp_ns: r.stamp_ns,
            left: Err(FrameIssue::new("no left frame paired")),
            right: Ok(r),
            robot: None,
        });
    }
    frames.sort_by_key(|f| f.stamp_ns);
    if !frames.is_empty() {
        for (t, p) in robots {
            let k = frames.partition_point(|f| f.stamp_ns < t);
            let nearest = if k == 0 {
                0
            } else if k == frames.len() || t - frames[k - 1].stamp_ns <= frames[k].stamp_ns - t {
                k - 1
            } else {
                k
            };
            let dt = (t - frames[nearest].stamp_ns).abs();
            let slot = &mut frames[nearest].robot;
            if slot.is_none_or(|(d, _)| dt < d) {
                *slot = Some((dt, p));
            }
        }
    }
    frames
}

// ---------------------------------------------------------------------------------------
// Writing

/// Options of the [`McapWriter`].
#[derive(Debug, Clone, Copy)]
pub struct McapWriteOptions {
    /// Chunk size in bytes; `None` writes no chunks. Smaller chunks lose less of a file
    /// that is cut short (a cut chunk is lost whole). Default 1 MiB.
    pub chunk_size: Option<u64>,
    /// Chunk compression (default none: the frames are PNG/JPEG already).
    pub compression: Option<mcap::Compression>,
}

impl Default for McapWriteOptions {
    fn default() -> Self {
        McapWriteOptions {
            chunk_size: Some(1 << 20),
            compression: None,
        }
    }
}

/// Writes a recording in the MCAP form, frame by frame: schemas `ros2msg`, messages
/// `cdr`, log and publish time = header stamp. The metadata record is written first, so
/// a file cut short still has it.
pub struct McapWriter {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
    last: Option<(u64, f64)>,
    frames: usize,
}

fn mcap_err(path: &Path, e: mcap::McapError) -> RecordingError {
    RecordingError::write(path, e.to_string())
}

impl McapWriter {
    /// Creates the file (refusing one that exists) and writes the metadata record.
    pub fn create(path: &Path, meta: &RecordingMeta) -> Result<Self, RecordingError> {
        Self::create_with_options(path, meta, McapWriteOptions::default())
    }

    /// [`create`](Self::create) with options.
    pub fn create_with_options(
        path: &Path,
        meta: &RecordingMeta,
        options: McapWriteOptions,
    ) -> Result<Self, RecordingError> {
        meta.validate(path)?;
        let file = File::create_new(path).map_err(|e| RecordingError::io("cannot create", path, e))?;
        let opts = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(options.compression)
            .use_chunks(options.chunk_size.is_some())
            .chunk_size(options.chunk_size);
        let mut writer = opts.create(BufWriter::new(file)).map_err(|e| mcap_err(path, e))?;
        writer
            .write_metadata(&Metadata {
                name: METADATA_NAME.into(),
                metadata: meta_to_map(meta),
            })
            .map_err(|e| mcap_err(path, e))?;
        Ok(McapWriter {
            path: path.to_path_buf(),
            writer: Some(writer),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            last: None,
            frames: 0,
        })
    }

    /// The number of frames written so far.
    pub fn frames_written(&self) -> usize {
        self.frames
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, RecordingError> {
        let path = self.path.clone();
        self.writer
            .as_mut()
            .ok_or_else(|| RecordingError::write(&path, "writer already finished"))
    }

    fn channel(&mut self, topic: &str, schema: &'static str) -> Result<u16, RecordingError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let path = self.path.clone();
        let schema_id = match self.schemas.get(schema) {
            Some(&id) => id,
            None => {
                let def = ros2::definition(schema)
                    .ok_or_else(|| RecordingError::write(&path, format!("no definition of schema {schema}")))?;
                let id = self
                    .writer()?
                    .add_schema(schema, "ros2msg", def.as_bytes())
                    .map_err(|e| mcap_err(&path, e))?;
                self.schemas.insert(schema, id);
                id
            }
        };
        let id = self
            .writer()?
            .add_channel(schema_id, topic, "cdr", &BTreeMap::new())
            .map_err(|e| mcap_err(&path, e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    fn write_msg(
        &mut self,
        topic: &str,
        schema: &'static str,
        stamp_ns: i64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let channel_id = self.channel(topic, schema)?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: stamp_ns.max(0) as u64,
            publish_time: stamp_ns.max(0) as u64,
        };
        let path = self.path.clone();
        self.writer()?
            .write_to_known_channel(&header, data)
            .map_err(|e| mcap_err(&path, e))
    }

    fn header(side: Option<Side>, stamp_ns: i64) -> Header {
        Header {
            stamp: Time::from_ns(stamp_ns).unwrap_or_default(),
            frame_id: match side {
                Some(Side::Left) => "stereo_left",
                Some(Side::Right) => "stereo_right",
                None => "robot_base",
            }
            .into(),
        }
    }

    fn begin_frame(&mut self, frame: u64, t_s: f64) -> Result<i64, RecordingError> {
        check_order(&self.path, self.last, frame, t_s)?;
        let ns = (t_s * 1e9).round();
        if ns > f64::from(i32::MAX) * 1e9 {
            return Err(RecordingError::write(
                &self.path,
                format!("frame {frame}: t_s {t_s} out of range for a ROS time"),
            ));
        }
        Ok(ns as i64)
    }

    fn end_frame(
        &mut self,
        frame: u64,
        t_s: f64,
        stamp_ns: i64,
        robot_mm: Option<Vector3<f64>>,
    ) -> Result<(), RecordingError> {
        if let Some(p) = robot_mm {
            let m = p / 1000.0;
            let msg = PointStamped {
                header: Self::header(None, stamp_ns),
                point: Point { x: m.x, y: m.y, z: m.z },
            };
            let data = ros2::encode(&msg).map_err(|e| RecordingError::write(&self.path, e))?;
            self.write_msg(ROBOT_TOPIC, ros2::POINT_STAMPED_NAME, stamp_ns, &data)?;
        }
        self.last = Some((frame, t_s));
        self.frames += 1;
        Ok(())
    }

    fn write_side(&mut self, side: Side, stamp_ns: i64, image: &EncodedImage) -> Result<(), RecordingError> {
        let header = Self::header(Some(side), stamp_ns);
        let (topic, schema, data) = match image {
            EncodedImage::Compressed { format, bytes, .. } => {
                let msg = CompressedImage {
                    header,
                    format: format.ros_format().into(),
                    data: Bytes(bytes.clone()),
                };
                (image_topic(side, true), ros2::COMPRESSED_NAME, ros2::encode(&msg))
            }
            EncodedImage::Rgb8 {
                width, height, pixels, ..
            } => {
                let msg = Image {
                    header,
                    height: *height,
                    width: *width,
                    encoding: "rgb8".into(),
                    is_bigendian: 0,
                    step: width * 3,
                    data: Bytes(pixels.clone()),
                };
                (image_topic(side, false), ros2::IMAGE_NAME, ros2::encode(&msg))
            }
        };
        let data = data.map_err(|e| RecordingError::write(&self.path, e))?;
        self.write_msg(&topic, schema, stamp_ns, &data)
    }

    /// Writes one frame of encoded images (`ext` "png", "jpg" or "jpeg", matching the
    /// bytes) as `sensor_msgs/CompressedImage`, and the robot reading (in metres) as a
    /// `geometry_msgs/PointStamped`, all stamped `t_s`. `frame` only has to increase:
    /// MCAP frame numbers are the index in stamp order.
    pub fn write_frame(&mut self, f: &EncodedFrame<'_>) -> Result<(), RecordingError> {
        let lf = check_encoded(&self.path, Side::Left, f.left, f.left_ext)?;
        let rf = check_encoded(&self.path, Side::Right, f.right, f.right_ext)?;
        let l = EncodedImage::Compressed {
            format: lf,
            bytes: f.left.to_vec(),
            source: String::new(),
        };
        let r = EncodedImage::Compressed {
            format: rf,
            bytes: f.right.to_vec(),
            source: String::new(),
        };
        self.write_encoded(f.frame, f.t_s, f.robot_mm, &l, &r)
    }

    /// Writes one frame of decoded images as raw `sensor_msgs/Image` rgb8.
    pub fn write_frame_rgb(
        &mut self,
        frame: u64,
        t_s: f64,
        robot_mm: Option<Vector3<f64>>,
        left: &RgbImage,
        right: &RgbImage,
    ) -> Result<(), RecordingError> {
        let raw = |img: &RgbImage| EncodedImage::Rgb8 {
            width: img.width(),
            height: img.height(),
            pixels: img.as_raw().clone(),
            source: String::new(),
        };
        self.write_encoded(frame, t_s, robot_mm, &raw(left), &raw(right))
    }

    /// Writes one frame as read from another recording: compressed images as
    /// `CompressedImage`, raw ones as `Image` rgb8.
    pub fn write_encoded(
        &mut self,
        frame: u64,
        t_s: f64,
        robot_mm: Option<Vector3<f64>>,
        left: &EncodedImage,
        right: &EncodedImage,
    ) -> Result<(), RecordingError> {
        let stamp = self.begin_frame(frame, t_s)?;
        self.write_side(Side::Left, stamp, left)?;
        self.write_side(Side::Right, stamp, right)?;
        self.end_frame(frame, t_s, stamp, robot_mm)
    }

    /// Writes a single raw image message (tests: odd encodings, unpaired frames).
    #[cfg(test)]
    pub(crate) fn write_raw_message(&mut self, side: Side, t_s: f64, img: &Image) -> Result<(), RecordingError> {
        let stamp = (t_s * 1e9).round() as i64;
        let mut img = img.clone();
        img.header = Self::header(Some(side), stamp);
        let data = ros2::encode(&img).map_err(|e| RecordingError::write(&self.path, e))?;
        self.write_msg(&image_topic(side, false), ros2::IMAGE_NAME, stamp, &data)
    }

    /// Attaches `truth.json` when given, writes the summary and closes the file.
    pub fn finish(mut self, truth: Option<&Truth>) -> Result<PathBuf, RecordingError> {
        let path = self.path.clone();
        let mut writer = self
            .writer
            .take()
            .ok_or_else(|| RecordingError::write(&path, "writer already finished"))?;
        if let Some(truth) = truth {
            let json = truth.to_json();
            writer
                .attach(&mcap::Attachment {
                    log_time: 0,
                    create_time: 0,
                    name: TRUTH_ATTACHMENT.into(),
                    media_type: "application/json".into(),
                    data: std::borrow::Cow::Borrowed(json.as_bytes()),
                })
                .map_err(|e| mcap_err(&path, e))?;
        }
        writer.finish().map_err(|e| mcap_err(&path, e))?;
        writer
            .into_inner()
            .flush()
            .map_err(|e| RecordingError::io("cannot write", &path, e))?;
        Ok(path)
    }
}
