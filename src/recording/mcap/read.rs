//! Reading the MCAP form: an index pass at open (stamps, robot readings, small records),
//! then the images read in a second pass as the frames are yielded.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::{Read, Seek};
use std::path::Path;

use mcap::records::Record;
use nalgebra::Vector3;

use super::meta::meta_from_map;
use super::pairing::{ImgRec, pair};
use super::scan::{Loc, MessageFetcher, Scanner};
use super::{METADATA_NAME, ROBOT_TOPIC, TRUTH_ATTACHMENT};
use crate::recording::ros2::{self, CompressedHead, CompressedImage, Image, ImageHead, PointStamped};
use crate::recording::{
    CompressedFormat, EncodedImage, FrameIssue, RawPair, RecordingError, RecordingEvent, RecordingMeta, Truth,
};
use crate::rig::Side;

/// One image message, decoded when its frame is about to be yielded.
enum ImgContent {
    Compressed { format: String, data: Vec<u8> },
    Raw(Image),
    Bad(String),
}

struct ImgMsg {
    stamp_ns: i64,
    topic: std::sync::Arc<str>,
    content: ImgContent,
}

/// One side of a frame still to be yielded.
enum Slot {
    Issue(FrameIssue),
    /// Its message is read when the frame is yielded.
    Waiting(ImgRec),
    /// Boxed: every frame of a long file has two slots, most of them `Waiting`.
    Ready(Box<ImgMsg>),
    Taken,
}

struct PlannedFrame {
    stamp_ns: i64,
    sides: [Slot; 2],
    robot: Option<(u64, Vector3<f64>)>,
}

/// The frames of an MCAP recording: paired at open from an index pass, each image read
/// by seeking to its record when its frame is yielded. Nothing is held for frames not yet
/// yielded, so memory does not grow with the file, whatever the order of its messages.
pub(crate) struct McapFrames {
    notes: std::vec::IntoIter<String>,
    frames: Vec<PlannedFrame>,
    next: usize,
    fetcher: MessageFetcher,
    first_ns: i64,
    truncated: Option<String>,
}

impl McapFrames {
    pub(crate) fn len(&self) -> usize {
        self.frames.len() - self.next
    }

    /// Images read and not yet yielded, and the fetcher's cursors (open now, opened in all).
    #[cfg(test)]
    pub(crate) fn held(&self) -> (usize, (usize, usize)) {
        let read = |s: &Slot| matches!(s, Slot::Ready(m) if !matches!(m.content, ImgContent::Bad(_)));
        let held = self.frames[self.next..]
            .iter()
            .flat_map(|f| f.sides.iter())
            .filter(|s| read(s))
            .count();
        (held, self.fetcher.cursors())
    }

    /// Bytes the plan holds per frame (the index's share of memory: it grows with the
    /// number of frames, a constant per frame, whatever the images).
    #[cfg(test)]
    pub(crate) const PLAN_BYTES_PER_FRAME: usize = std::mem::size_of::<PlannedFrame>();

    /// Reads the images of frame `i`.
    fn fill(&mut self, i: usize) {
        for side in 0..2 {
            let slot = &mut self.frames[i].sides[side];
            let rec = match std::mem::replace(slot, Slot::Taken) {
                Slot::Waiting(rec) => rec,
                other => {
                    *slot = other;
                    continue;
                }
            };
            let compressed = rec.compressed;
            let read = self.fetcher.fetch(rec.loc, |data| {
                if compressed {
                    ros2::decode::<CompressedImage>(data).map(|m| ImgContent::Compressed {
                        format: m.format,
                        data: m.data.0,
                    })
                } else {
                    ros2::decode::<Image>(data).map(ImgContent::Raw)
                }
                .unwrap_or_else(ImgContent::Bad)
            });
            self.frames[i].sides[side] = match read {
                Ok(content) => Slot::Ready(Box::new(ImgMsg {
                    stamp_ns: rec.stamp_ns,
                    topic: rec.topic,
                    content,
                })),
                Err(why) => Slot::Issue(FrameIssue(format!(
                    "image {} (message {}) could not be read: {why}",
                    rec.topic, rec.loc.message
                ))),
            };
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
            let f = &mut self.frames[i];
            let t_s = (f.stamp_ns - self.first_ns) as f64 / 1e9;
            let first_ns = self.first_ns;
            let [left, right] = std::mem::replace(&mut f.sides, [Slot::Taken, Slot::Taken]);
            let side = |side: Side, slot: Slot| match slot {
                Slot::Issue(issue) => Err(issue),
                Slot::Ready(m) => {
                    let t = (m.stamp_ns - first_ns) as f64 / 1e9;
                    to_encoded(side, *m, t)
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

struct ChannelInfo {
    topic: std::sync::Arc<str>,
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
        ROBOT_TOPIC => Some(Role::Robot),
        _ => Side::BOTH
            .into_iter()
            .find(|&side| topic == super::image_topic(side, false) || topic == super::image_topic(side, true))
            .map(Role::Image),
    }
}

/// What the index pass gathers.
struct IndexPass<'a> {
    path: &'a Path,
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, ChannelInfo>,
    meta_map: Option<std::collections::BTreeMap<String, String>>,
    truth: Option<Truth>,
    images: [Vec<ImgRec>; 2],
    robots: Vec<(i64, Vector3<f64>)>,
    notes: Vec<String>,
    noted_channels: HashSet<u16>,
    messages: usize,
    last_log_ns: Option<u64>,
    data_end: bool,
}

impl<'a> IndexPass<'a> {
    fn new(path: &'a Path) -> Self {
        Self {
            path,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            meta_map: None,
            truth: None,
            images: [Vec::new(), Vec::new()],
            robots: Vec::new(),
            notes: Vec::new(),
            noted_channels: HashSet::new(),
            messages: 0,
            last_log_ns: None,
            data_end: false,
        }
    }

    fn record(&mut self, record: Record<'_>, loc: Loc) -> Result<(), RecordingError> {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                let info = ChannelInfo {
                    topic: c.topic.into(),
                    schema,
                    encoding: c.message_encoding,
                };
                self.channels.insert(c.id, info);
            }
            Record::Metadata(m) if m.name == METADATA_NAME => self.meta_map = Some(m.metadata),
            Record::Attachment { header, data, .. } if header.name == TRUTH_ATTACHMENT => {
                // The estimator never needs the truth: one that does not read is reported
                // and the recording is processed without it.
                let text = String::from_utf8_lossy(&data);
                match Truth::from_json(&text, &self.path.join(TRUTH_ATTACHMENT)) {
                    Ok(t) => self.truth = Some(t),
                    Err(e) => self.notes.push(format!("{e}; processed without ground truth")),
                }
            }
            Record::DataEnd(_) => self.data_end = true,
            Record::Message { header, data } => self.message(header.channel_id, header.log_time, &data, loc),
            _ => {}
        }
        Ok(())
    }

    fn message(&mut self, channel_id: u16, log_time: u64, data: &[u8], loc: Loc) {
        self.messages += 1;
        self.last_log_ns = Some(log_time);
        let Some(ch) = self.channels.get(&channel_id) else {
            return;
        };
        let Some(role) = role_of(&ch.topic) else { return };
        if !ch.encoding.eq_ignore_ascii_case("cdr") {
            if self.noted_channels.insert(channel_id) {
                self.notes.push(format!(
                    "{}: topic {} has message encoding \"{}\", not cdr; its messages are left out",
                    self.path.display(),
                    ch.topic,
                    ch.encoding
                ));
            }
            return;
        }
        let log_ns = i64::try_from(log_time).unwrap_or(i64::MAX);
        match role {
            Role::Robot => self.robot(data, log_ns),
            Role::Image(side) => {
                let compressed = if ch.schema.is_empty() {
                    ch.topic.ends_with("/compressed")
                } else {
                    ch.schema.contains("CompressedImage")
                };
                let head = if compressed {
                    ros2::decode::<CompressedHead>(data).map(|m| m.header)
                } else {
                    ros2::decode::<ImageHead>(data).map(|m| m.header)
                };
                let (stamp_ns, bad) = match head {
                    Ok(h) => (h.stamp.ns(), None),
                    Err(e) => (log_ns, Some(e)),
                };
                let topic = ch.topic.clone();
                self.images[side as usize].push(ImgRec {
                    loc,
                    stamp_ns,
                    topic,
                    compressed,
                    bad,
                });
            }
        }
    }

    fn robot(&mut self, data: &[u8], log_ns: i64) {
        match ros2::decode::<PointStamped>(data) {
            Ok(p) => {
                let v = Vector3::new(p.point.x, p.point.y, p.point.z) * 1000.0;
                if v.iter().all(|x| x.is_finite()) {
                    self.robots.push((p.header.stamp.ns(), v));
                } else {
                    self.notes.push(format!(
                        "{ROBOT_TOPIC} at stamp {:.3} s: position is not finite, left out",
                        p.header.stamp.ns() as f64 / 1e9
                    ));
                }
            }
            Err(e) => self.notes.push(format!(
                "{ROBOT_TOPIC} message logged at {:.3} s: {e}; left out",
                log_ns as f64 / 1e9
            )),
        }
    }

    /// Where the file was cut, if it was, given the read error that stopped the pass.
    fn cut(&mut self, error: Option<String>, file_len: u64) -> Option<String> {
        let messages = self.messages;
        match error {
            Some(e) => {
                let where_ = match self.last_log_ns {
                    Some(t) => format!("after {messages} messages (last logged at {:.3} s)", t as f64 / 1e9),
                    None => format!("after {messages} messages"),
                };
                let msg = format!(
                    "{} ({file_len} bytes): file cut or damaged {where_}: {e}",
                    self.path.display()
                );
                if self.data_end {
                    self.notes
                        .push(format!("{msg} (in the summary section; all messages were read)"));
                    None
                } else {
                    Some(msg)
                }
            }
            None if !self.data_end => Some(format!(
                "{}: file ends without its data-end record after {messages} messages (cut short?)",
                self.path.display()
            )),
            None => None,
        }
    }
}

/// Opens the file and checks that it starts with the MCAP magic.
fn open_mcap_file(path: &Path) -> Result<(File, u64), RecordingError> {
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
    Ok((file, file_len))
}

/// The frames to yield, from the pairing.
fn plan(paired: Vec<super::pairing::Paired>) -> Vec<PlannedFrame> {
    let slot = |r: Result<ImgRec, FrameIssue>| match r {
        Err(issue) => Slot::Issue(issue),
        Ok(rec) => match rec.bad {
            Some(why) => Slot::Ready(Box::new(ImgMsg {
                stamp_ns: rec.stamp_ns,
                topic: rec.topic,
                content: ImgContent::Bad(why),
            })),
            None => Slot::Waiting(rec),
        },
    };
    paired
        .into_iter()
        .map(|p| PlannedFrame {
            stamp_ns: p.stamp_ns,
            sides: [slot(p.left), slot(p.right)],
            robot: p.robot,
        })
        .collect()
}

/// Opens an MCAP recording: metadata, truth attachment, and the paired frames.
///
/// Reads the file once through, keeping only stamps, robot readings and the small
/// records; the images are read in a second pass while iterating.
pub(crate) fn open(path: &Path) -> Result<(RecordingMeta, Option<Truth>, McapFrames), RecordingError> {
    let (file, file_len) = open_mcap_file(path)?;
    let mut scanner = Scanner::start(file, file_len).map_err(|e| RecordingError::invalid(path, e))?;
    let mut pass = IndexPass::new(path);
    let error = loop {
        match scanner.next_with(|record, loc| pass.record(record, loc)) {
            None => break None,
            Some(Ok(r)) => r?,
            Some(Err(e)) => break Some(e),
        }
    };
    let truncated = pass.cut(error, file_len);
    let unreadable = |what: &str| match &truncated {
        // The damage came before anything usable: the file is not a readable recording.
        Some(cut) => RecordingError::invalid(
            path,
            format!("{what}: {}", cut.trim_start_matches(&format!("{}: ", path.display()))),
        ),
        None => RecordingError::invalid(path, what.to_string()),
    };
    let meta_map = pass
        .meta_map
        .take()
        .ok_or_else(|| unreadable(&format!("no \"{METADATA_NAME}\" metadata record")))?;
    let meta = meta_from_map(&meta_map, path)?;
    let [lefts, rights] = std::mem::take(&mut pass.images);
    if truncated.is_some() && lefts.is_empty() && rights.is_empty() {
        return Err(unreadable("no image message before the damage"));
    }
    let paired = pair(lefts, rights, std::mem::take(&mut pass.robots), meta.fps);
    let first_ns = paired.first().map_or(0, |f| f.stamp_ns);
    let meta = RecordingMeta {
        t0_unix_ns: paired.first().map(|f| f.stamp_ns),
        ..meta
    };
    let frames = McapFrames {
        notes: std::mem::take(&mut pass.notes).into_iter(),
        frames: plan(paired),
        next: 0,
        fetcher: MessageFetcher::new(path, file_len),
        first_ns,
        truncated,
    };
    Ok((meta, pass.truth, frames))
}
