//! Reading the MCAP form: an index pass at open (stamps, robot readings, small records),
//! then the images read in a second pass as the frames are yielded.

use std::fs::File;
use std::io::{Read, Seek};
use std::path::Path;
use std::sync::Arc;

use nalgebra::Vector3;

use super::METADATA_NAME;
use super::index::IndexPass;
use super::meta::meta_from_map;
use super::pairing::{ImgRec, pair};
use super::prefetch::Prefetch;
use super::scan::{MessageFetcher, Scanner};
use super::select;
use crate::recording::options::RecordingOptions;
use crate::recording::ros2::{self, CompressedImage, Image, ImagePrefix};
use crate::recording::{
    BufferPool, CompressedFormat, EncodedImage, FrameIssue, RawPair, RecordingError, RecordingEvent, RecordingMeta,
    Truth,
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
    /// The buffers raw images are read into.
    pool: Arc<BufferPool>,
}

impl McapFrames {
    /// The buffers raw images are read into, for the pipeline to give back.
    pub(crate) fn buffer_pool(&self) -> Arc<BufferPool> {
        Arc::clone(&self.pool)
    }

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
            let pool = &self.pool;
            let direct = match (compressed, rec.loc.data_at, rec.data_len) {
                (false, Some(at), len @ 1..) => self.fetcher.read_image_at(rec.loc.file, at.get(), len, pool).ok(),
                _ => None,
            };
            let read = match direct {
                Some(image) => Ok(ImgContent::Raw(image)),
                None => self.fetcher.fetch(rec.loc, |data| {
                    if compressed {
                        ros2::decode::<CompressedImage>(data).map(|m| ImgContent::Compressed {
                            format: m.format,
                            data: m.data.0,
                        })
                    } else {
                        ImagePrefix::decode(data).and_then(|(head, pixels)| {
                            let pixels = data.get(pixels).ok_or("its pixels run past the message")?;
                            let mut buf = pool.take(pixels.len());
                            buf.extend_from_slice(pixels);
                            Ok(ImgContent::Raw(head.into_image(buf)))
                        })
                    }
                    .unwrap_or_else(ImgContent::Bad)
                }),
            };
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

/// The index pass over file number `index` of the recording: `Ok(Some(why))` when it is
/// cut or damaged there (everything before is in `pass`).
fn index_file<'a>(
    pass: &mut IndexPass<'a>,
    file_path: &'a Path,
    file: File,
    file_len: u64,
    index: u32,
) -> Result<Option<String>, RecordingError> {
    let scanner = Scanner::start(file, file_len, index).map_err(|e| RecordingError::invalid(file_path, e))?;
    pass.start_file(file_path, index);
    std::thread::scope(|scope| {
        // Every other chunk read ahead on a second thread (see `prefetch`); without it
        // (the file could not be opened again), the pass reads them all itself.
        let mut scanner = match Prefetch::spawn(scope, file_path, file_len, mcap::MAGIC.len() as u64) {
            Ok(prefetch) => scanner.with_prefetch(prefetch),
            Err(_) => scanner,
        };
        loop {
            match scanner.next_with(|record, loc| pass.record(record, loc)) {
                None => break Ok(None),
                Some(Ok(r)) => r?,
                Some(Err(e)) => break Ok(Some(e)),
            }
        }
    })
}

/// Decodes one CDR image message as it arrives from a live feed (`sensor_msgs/msg/Image`
/// or, `compressed`, `CompressedImage`): its header stamp (ns) and the image the pipeline
/// gets, the same conversion as for a stored message; a bad message is a [`FrameIssue`]
/// naming `side` and `topic`.
#[cfg(feature = "live")]
pub(crate) fn decode_image_message(
    side: Side,
    topic: &str,
    compressed: bool,
    data: &[u8],
) -> Result<(i64, EncodedImage), FrameIssue> {
    let read = if compressed {
        ros2::decode::<CompressedImage>(data).map(|m| {
            let stamp_ns = m.header.stamp.ns();
            (
                stamp_ns,
                ImgContent::Compressed {
                    format: m.format,
                    data: m.data.0,
                },
            )
        })
    } else {
        ros2::decode::<Image>(data).map(|m| (m.header.stamp.ns(), ImgContent::Raw(m)))
    };
    let (stamp_ns, content) = read.map_err(|why| FrameIssue(format!("{} image {topic}: {why}", side.name())))?;
    let msg = ImgMsg {
        stamp_ns,
        topic: topic.into(),
        content,
    };
    Ok((stamp_ns, to_encoded(side, msg, stamp_ns as f64 / 1e9)?))
}

/// Turns a stored message into the image the pipeline gets (bgr8 swapped, rows packed).
fn to_encoded(side: Side, m: ImgMsg, t_s: f64) -> Result<EncodedImage, FrameIssue> {
    let source = format!("{} image {} at t = {t_s:.3} s", side.name(), m.topic);
    // The message's own strings (format, encoding) are echoed: one line whatever they hold.
    let issue = |why: String| FrameIssue(crate::codec::one_line(&format!("{source}: {why}")));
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

/// Opens an MCAP recording — one `.mcap` file, or the files of a rosbag2 folder in the
/// order its `metadata.yaml` lists them — with its metadata, truth attachment and the
/// paired frames. A recording with the `stereo-recording` metadata record is read as the
/// project wrote it; one without it is an ordinary ROS 2 bag, read with `opts`
/// ([`super::select`]). The bool says which (true: its own metadata).
///
/// Reads the files once through, keeping only stamps, robot readings and the small
/// records; the images are read in a second pass while iterating.
pub(crate) fn open(
    path: &Path,
    opts: &RecordingOptions,
) -> Result<(RecordingMeta, Option<Truth>, McapFrames, bool), RecordingError> {
    let files = if path.is_dir() {
        super::bag::bag_files(path)?
    } else {
        vec![path.to_path_buf()]
    };
    let tf_pair = opts.tf_parent.clone().zip(opts.tf_child.clone());
    let mut pass = IndexPass::new(path, tf_pair);
    let mut lens = Vec::with_capacity(files.len());
    let mut truncated = None;
    for (k, file_path) in files.iter().enumerate() {
        let (file, file_len) = open_mcap_file(file_path)?;
        lens.push((file_path.clone(), file_len));
        let index = u32::try_from(k).map_err(|_| RecordingError::invalid(path, "more than 2³² files"))?;
        let error = index_file(&mut pass, file_path, file, file_len, index)?;
        match pass.cut(error, file_len) {
            // A file of a bag cut before the last: its messages before the cut and the
            // later files are read; the cut is said in a note.
            Some(cut) if k + 1 < files.len() => pass
                .notes
                .push((None, format!("{cut}; the bag's later files are read on"))),
            cut => truncated = cut,
        }
    }
    let unreadable = |what: &str| match &truncated {
        // The damage came before anything usable: the file is not a readable recording.
        Some(cut) => RecordingError::invalid(
            path,
            format!("{what}: {}", cut.trim_start_matches(&format!("{}: ", path.display()))),
        ),
        None => RecordingError::invalid(path, what.to_string()),
    };
    let own_meta = pass.meta_map.is_some();
    let chosen = match &pass.meta_map {
        Some(_) => select::project_topics(&pass.topics),
        None => select::bag_topics(&pass.topics, opts).map_err(|e| {
            unreadable(&format!(
                "no \"{METADATA_NAME}\" metadata record, read as a ROS 2 bag: {e}"
            ))
        })?,
    };
    let take_images = |pass: &mut IndexPass<'_>, ks: &[usize]| {
        let mut all: Vec<ImgRec> = ks
            .iter()
            .flat_map(|&k| std::mem::take(&mut pass.topics[k].images))
            .collect();
        // In the order they were read (two topics of one side merge as one).
        all.sort_by_key(|r| (r.loc.file, r.loc.message));
        all
    };
    let mut lefts = take_images(&mut pass, &chosen.left);
    let rights = take_images(&mut pass, &chosen.right);
    if truncated.is_some() && lefts.is_empty() && rights.is_empty() {
        return Err(unreadable("no image message before the damage"));
    }
    let robots = chosen
        .robot
        .map(|k| std::mem::take(&mut pass.topics[k].poses))
        .unwrap_or_default();
    let mut fetcher = MessageFetcher::new(lens);
    let mut notes: Vec<String> = Vec::new();
    let meta = match &pass.meta_map {
        Some(map) => meta_from_map(map, path)?,
        None => {
            lefts.sort_by_key(|m| m.stamp_ns);
            let (fps, median_ns) = select::fps_from_stamps(&lefts);
            let firsts: Vec<&ImgRec> = lefts.iter().chain(rights.iter()).collect();
            let size = select::image_size(&mut fetcher, &firsts).map_err(|e| unreadable(&e))?;
            // A log of the project's own carries the run's rotation in its /tf_static.
            let log_rotation = (chosen.project_log && opts.rig_from_robot.is_none())
                .then_some(pass.log_rig_from_robot)
                .flatten();
            let meta = select::bag_meta(size, fps, opts, log_rotation);
            meta.validate(path)
                .map_err(|e| unreadable(&format!("read as a ROS 2 bag: {e}")))?;
            notes.push(format!(
                "{}: {}",
                path.display(),
                select::describe(&pass.topics, &chosen, &meta, median_ns, log_rotation.is_some())
            ));
            meta
        }
    };
    notes.extend(
        std::mem::take(&mut pass.notes)
            .into_iter()
            .filter(|(topic, _)| topic.is_none_or(|k| chosen.uses(k)))
            .map(|(_, text)| text),
    );
    let paired = pair(lefts, rights, robots, meta.fps);
    let first_ns = paired.first().map_or(0, |f| f.stamp_ns);
    // The first paired frame's stamp is t_s = 0: a bag's are wall-clock times, and the
    // project's own MCAP files are stamped from their t0 (see `McapWriter`).
    let meta = RecordingMeta {
        t0_unix_ns: paired.first().map(|f| f.stamp_ns),
        ..meta
    };
    let frames = McapFrames {
        notes: notes.into_iter(),
        frames: plan(paired),
        next: 0,
        fetcher,
        first_ns,
        truncated,
        pool: BufferPool::new(),
    };
    Ok((meta, pass.truth, frames, own_meta))
}

/// The one test here is of the live pipeline's decoding (feature `live`).
#[cfg(all(test, feature = "live"))]
mod tests {
    use super::*;
    use crate::recording::ros2::{Bytes, Header};

    #[test]
    fn a_format_or_encoding_with_line_breaks_is_a_one_line_issue() {
        // Found by the `live` fuzz target (tests/fuzz_corpus/live/): the format string
        // of a CompressedImage was echoed as it was, line breaks and all.
        let compressed = ros2::encode(&CompressedImage {
            header: Header::default(),
            format: "\n      rgb8".into(),
            data: Bytes(vec![1, 2, 3]),
        })
        .unwrap();
        let raw = ros2::encode(&Image {
            header: Header::default(),
            height: 1,
            width: 1,
            encoding: "a\nb\r\nc".into(),
            is_bigendian: 0,
            step: 3,
            data: Bytes(vec![0; 3]),
        })
        .unwrap();
        for (data, compressed) in [(compressed, true), (raw, false)] {
            let issue = decode_image_message(Side::Left, "k", compressed, &data)
                .err()
                .unwrap()
                .0;
            assert!(!issue.contains(['\n', '\r']), "{issue:?}");
            assert!(issue.contains("not supported"), "{issue}");
        }
    }
}
