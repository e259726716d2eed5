//! Target `mcap`: MCAP recordings, container and CDR payloads.
//!
//! Bases, written with the crate's own `McapWriter` (30 frames of 64×48 images with both
//! markers, robot readings in three stations of 10 frames): PNG frames in small uncompressed chunks; raw
//! rgb8 frames without chunks; JPEG frames in zstd chunks; PNG frames in lz4 chunks with
//! the truth attachment.
//!
//! Mutations, on the parsed record structure (chunks opened when uncompressed, their
//! CRC then recomputed, zeroed or left stale): record length fields (top level or in a
//! chunk) to huge values (2^40, near u64::MAX, ±1); chunk header fields (times,
//! uncompressed size, CRC, compression name, records length); records duplicated,
//! removed, swapped, moved to the end; message times, channel ids and sequence numbers;
//! channel topics, encodings and schema ids; schema names; the metadata map's values
//! (fps, image size, rig_from_robot, format); the truth attachment's bytes; CDR
//! payloads decoded and re-encoded with string/sequence length prefixes huge or off by
//! one, width/height huge, step mismatched, encodings changed, data cut, big-endian
//! encapsulation, stamps at their limits, robot coordinates NaN/inf; plus byte-level
//! havoc (bit flips, truncation at any offset, insertions and deletions).
//!
//! Checks: `open_recording` gives a one-line error, or reads through (every image
//! decoded or skipped with a one-line issue, frame count as announced, the truncation
//! reported last); sometimes the pipeline runs on it and sometimes the command line.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use stereoservo::codec::{encode_jpeg, encode_png};
use stereoservo::recording::{EncodedFrame, McapWriteOptions, McapWriter, RecordingMeta, Truth};
use stereoservo::sim::point::paper_rig_from_robot;

use crate::Depth;
use crate::common::{Input, fixture, reach, reach_read, read_through_with, run_cli, run_pipeline_on, work_dir};
use crate::mutate::{NUMBER_TEXTS, Rng, crc32, havoc, interesting_f64, interesting_u32, interesting_u64, odd_string};

/// How far a case gets, and the least share of cases that get there (`Depth::p_min`).
///
/// [`mutate`] leaves the base file unchanged with p = 1/4 (no structure change) · 2/3
/// (no byte havoc) = 1/6. An unchanged base is a valid recording of 30 frames of 64×48
/// PNG, raw or JPEG images with both markers: it opens, yields its 30 frames and decodes
/// their images. (The other cases reach these levels often too, but not by any rate
/// the generator fixes.) The pipeline runs on an opened case whose digest is even (the
/// FNV hash taken as a fair coin): 1/12.
pub const DEPTHS: &[Depth] = &[
    Depth {
        name: "opened",
        p_min: 1.0 / 6.0,
    },
    Depth {
        name: "yielded a frame",
        p_min: 1.0 / 6.0,
    },
    Depth {
        name: "decoded an image",
        p_min: 1.0 / 6.0,
    },
    Depth {
        name: "ran the pipeline",
        p_min: 1.0 / 12.0,
    },
];

const MAGIC: &[u8] = &[0x89, b'M', b'C', b'A', b'P', 0x30, b'\r', b'\n'];
const OP_FOOTER: u8 = 0x02;
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_ATTACHMENT: u8 = 0x09;
const OP_METADATA: u8 = 0x0c;

/// A grey 64×48 image with the yellow target and the red end-effector mark.
pub fn marker_image(shift: f64, station: usize) -> RgbImage {
    let mut img = RgbImage::from_pixel(64, 48, Rgb([110, 110, 110]));
    let dy = station as f64;
    for (x, y, p) in img.enumerate_pixels_mut() {
        let (x, y) = (f64::from(x), f64::from(y));
        if (x - 20.0 - shift).hypot(y - 22.0) <= 8.0 {
            *p = Rgb([230, 200, 30]);
        } else if (x - 44.0 - shift).hypot(y - 20.0 - dy) <= 5.5 {
            *p = Rgb([200, 25, 25]);
        }
    }
    img
}

struct Bases {
    files: Vec<Vec<u8>>,
    small: PathBuf,
}

fn write_base(path: &Path, variant: usize) -> Vec<u8> {
    write_frames(path, variant, 0..30)
}

/// A valid recording of `frames` (of the 30 of a base) as `variant` writes it (see
/// `write_base`): its bytes.
pub fn write_frames(path: &Path, variant: usize, frames: std::ops::Range<u64>) -> Vec<u8> {
    let mut meta = RecordingMeta::new(64, 48);
    meta.rig_from_robot = Some(paper_rig_from_robot());
    let opts = match variant {
        0 => McapWriteOptions {
            chunk_size: Some(4096),
            compression: None,
        },
        1 => McapWriteOptions {
            chunk_size: None,
            compression: None,
        },
        2 => McapWriteOptions {
            chunk_size: Some(8192),
            compression: Some(mcap::Compression::Zstd),
        },
        _ => McapWriteOptions {
            chunk_size: Some(2048),
            compression: Some(mcap::Compression::Lz4),
        },
    };
    let _ = std::fs::remove_file(path);
    let mut w = McapWriter::create_with_options(path, &meta, opts).expect("base MCAP");
    for i in frames {
        let station = (i / 10) as usize;
        let robot = Vector3::new(90.0 + 10.0 * station as f64, -230.0, 640.0);
        let (l, r) = (marker_image(4.0, station), marker_image(-4.0, station));
        let t_s = i as f64 * 0.04;
        if variant == 1 {
            w.write_frame_rgb(i, t_s, Some(robot), &l, &r).expect("raw frame");
        } else {
            let (enc, ext): (fn(&RgbImage) -> Vec<u8>, &str) = if variant == 2 {
                (|im| encode_jpeg(im, 90).expect("jpeg"), "jpg")
            } else {
                (|im| encode_png(im).expect("png"), "png")
            };
            let (lb, rb) = (enc(&l), enc(&r));
            w.write_frame(&EncodedFrame {
                frame: i,
                t_s,
                robot_mm: Some(robot),
                left: &lb,
                left_ext: ext,
                right: &rb,
                right_ext: ext,
            })
            .expect("frame");
        }
    }
    let truth = (variant == 3).then(|| Truth::read(&fixture("paper").join("truth.json")).expect("truth"));
    w.finish(truth.as_ref()).expect("finish");
    std::fs::read(path).expect("base MCAP bytes")
}

fn bases() -> &'static Bases {
    static B: OnceLock<Bases> = OnceLock::new();
    B.get_or_init(|| {
        let files = (0..4)
            .map(|v| write_base(&work_dir().join(format!("base-{v}.mcap")), v))
            .collect();
        Bases {
            files,
            small: work_dir().join("base-0.mcap"),
        }
    })
}

/// A small valid MCAP recording (30 frames of 64×48), for the other targets.
pub fn small_recording() -> &'static Path {
    &bases().small
}

// ---- the record structure -------------------------------------------------------

#[derive(Clone)]
struct Rec {
    op: u8,
    body: Vec<u8>,
    /// A length field that lies.
    len: Option<u64>,
}

#[derive(Clone, Copy, PartialEq)]
enum Crc {
    Valid,
    Zero,
    Stale,
}

#[derive(Clone)]
struct Chunk {
    start: u64,
    end: u64,
    size: Option<u64>,
    crc: u32,
    crc_mode: Crc,
    compression: Vec<u8>,
    records_len: Option<u64>,
    inner: Vec<Rec>,
    tail: Vec<u8>,
    len: Option<u64>,
}

#[derive(Clone)]
enum Node {
    Plain(Rec),
    Chunk(Chunk),
}

struct Mcap {
    nodes: Vec<Node>,
    tail: Vec<u8>,
}

fn u16_at(b: &[u8], i: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(i..i + 2)?.try_into().ok()?))
}
fn u32_at(b: &[u8], i: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(i..i + 4)?.try_into().ok()?))
}
fn u64_at(b: &[u8], i: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(i..i + 8)?.try_into().ok()?))
}

/// Records from `b[pos..]`, and what follows the last whole one.
fn parse_records(b: &[u8], mut pos: usize, stop_at_footer: bool) -> (Vec<Rec>, Vec<u8>) {
    let mut out = Vec::new();
    while pos + 9 <= b.len() {
        let op = b[pos];
        let Some(len) = u64_at(b, pos + 1) else { break };
        let Some(end) = (pos + 9)
            .checked_add(len as usize)
            .filter(|&e| e <= b.len() && len < 1 << 40)
        else {
            break;
        };
        out.push(Rec {
            op,
            body: b[pos + 9..end].to_vec(),
            len: None,
        });
        pos = end;
        if stop_at_footer && op == OP_FOOTER {
            break;
        }
    }
    (out, b[pos..].to_vec())
}

fn write_record(out: &mut Vec<u8>, op: u8, len: Option<u64>, body: &[u8]) {
    out.push(op);
    out.extend_from_slice(&len.unwrap_or(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
}

fn parse_chunk(body: &[u8]) -> Option<Chunk> {
    let start = u64_at(body, 0)?;
    let end = u64_at(body, 8)?;
    let _size = u64_at(body, 16)?;
    let crc = u32_at(body, 24)?;
    let clen = u32_at(body, 28)? as usize;
    let compression = body.get(32..32 + clen)?.to_vec();
    let rlen = u64_at(body, 32 + clen)? as usize;
    let records = body.get(40 + clen..(40 + clen).checked_add(rlen)?)?;
    if !compression.is_empty() {
        return None;
    }
    let (inner, tail) = parse_records(records, 0, false);
    Some(Chunk {
        start,
        end,
        size: None,
        crc,
        crc_mode: Crc::Valid,
        compression,
        records_len: None,
        inner,
        tail,
        len: None,
    })
}

fn chunk_body(c: &Chunk) -> Vec<u8> {
    let mut records = Vec::new();
    for r in &c.inner {
        write_record(&mut records, r.op, r.len, &r.body);
    }
    records.extend_from_slice(&c.tail);
    let crc = match c.crc_mode {
        Crc::Valid => crc32(&[&records]),
        Crc::Zero => 0,
        Crc::Stale => c.crc,
    };
    let mut b = Vec::new();
    b.extend_from_slice(&c.start.to_le_bytes());
    b.extend_from_slice(&c.end.to_le_bytes());
    b.extend_from_slice(&c.size.unwrap_or(records.len() as u64).to_le_bytes());
    b.extend_from_slice(&crc.to_le_bytes());
    b.extend_from_slice(&(c.compression.len() as u32).to_le_bytes());
    b.extend_from_slice(&c.compression);
    b.extend_from_slice(&c.records_len.unwrap_or(records.len() as u64).to_le_bytes());
    b.extend_from_slice(&records);
    b
}

fn parse(bytes: &[u8]) -> Option<Mcap> {
    if !bytes.starts_with(MAGIC) {
        return None;
    }
    let (recs, tail) = parse_records(bytes, MAGIC.len(), true);
    let nodes = recs
        .into_iter()
        .map(|r| match (r.op == OP_CHUNK).then(|| parse_chunk(&r.body)).flatten() {
            Some(c) => Node::Chunk(c),
            None => Node::Plain(r),
        })
        .collect();
    Some(Mcap { nodes, tail })
}

fn serialize(m: &Mcap) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    for n in &m.nodes {
        match n {
            Node::Plain(r) => write_record(&mut out, r.op, r.len, &r.body),
            Node::Chunk(c) => write_record(&mut out, OP_CHUNK, c.len, &chunk_body(c)),
        }
    }
    out.extend_from_slice(&m.tail);
    out
}

/// Every record, chunks' inner ones included: (node, inner index).
fn all_records(m: &Mcap) -> Vec<(usize, Option<usize>)> {
    let mut v = Vec::new();
    for (i, n) in m.nodes.iter().enumerate() {
        match n {
            Node::Plain(_) => v.push((i, None)),
            Node::Chunk(c) => v.extend((0..c.inner.len()).map(|j| (i, Some(j)))),
        }
    }
    v
}

fn record_mut(m: &mut Mcap, at: (usize, Option<usize>)) -> Option<&mut Rec> {
    match (&mut m.nodes[at.0], at.1) {
        (Node::Plain(r), None) => Some(r),
        (Node::Chunk(c), Some(j)) => c.inner.get_mut(j),
        _ => None,
    }
}

fn chunk_of(m: &mut Mcap, at: (usize, Option<usize>)) -> Option<&mut Chunk> {
    match &mut m.nodes[at.0] {
        Node::Chunk(c) => Some(c),
        Node::Plain(_) => None,
    }
}

/// Channel id → topic, from every channel record.
fn topics(m: &Mcap) -> Vec<(u16, String)> {
    let mut v = Vec::new();
    let mut visit = |r: &Rec| {
        if r.op == OP_CHANNEL
            && let (Some(id), Some(n)) = (u16_at(&r.body, 0), u32_at(&r.body, 4))
            && let Some(t) = r.body.get(8..8 + n as usize)
        {
            v.push((id, String::from_utf8_lossy(t).into_owned()));
        }
    };
    for n in &m.nodes {
        match n {
            Node::Plain(r) => visit(r),
            Node::Chunk(c) => c.inner.iter().for_each(&mut visit),
        }
    }
    v
}

// ---- CDR --------------------------------------------------------------------------

#[derive(Clone, Debug)]
enum Body {
    Image {
        height: u32,
        width: u32,
        encoding: Vec<u8>,
        encoding_len: Option<u32>,
        big_endian: u8,
        step: u32,
        data: Vec<u8>,
        data_len: Option<u32>,
    },
    Compressed {
        format: Vec<u8>,
        format_len: Option<u32>,
        data: Vec<u8>,
        data_len: Option<u32>,
    },
    Point([f64; 3]),
}

#[derive(Clone, Debug)]
struct Cdr {
    encap: [u8; 4],
    sec: u32,
    nanosec: u32,
    frame_id: Vec<u8>,
    frame_id_len: Option<u32>,
    body: Body,
}

struct CdrReader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl CdrReader<'_> {
    fn align(&mut self, n: usize) {
        let rel = self.pos - 4;
        self.pos = 4 + rel.div_ceil(n) * n;
    }
    fn u32(&mut self) -> Option<u32> {
        self.align(4);
        let v = u32_at(self.b, self.pos)?;
        self.pos += 4;
        Some(v)
    }
    fn u8(&mut self) -> Option<u8> {
        let v = *self.b.get(self.pos)?;
        self.pos += 1;
        Some(v)
    }
    fn f64(&mut self) -> Option<f64> {
        self.align(8);
        let v = u64_at(self.b, self.pos)?;
        self.pos += 8;
        Some(f64::from_bits(v))
    }
    fn string(&mut self) -> Option<Vec<u8>> {
        let n = self.u32()? as usize;
        let s = self.b.get(self.pos..self.pos.checked_add(n)?)?;
        self.pos += n;
        Some(s.strip_suffix(&[0]).unwrap_or(s).to_vec())
    }
    fn bytes(&mut self) -> Option<Vec<u8>> {
        let n = self.u32()? as usize;
        let s = self.b.get(self.pos..self.pos.checked_add(n)?)?;
        self.pos += n;
        Some(s.to_vec())
    }
}

#[derive(Clone, Copy)]
enum Kind {
    Image,
    Compressed,
    Point,
}

fn kind_of(topic: &str) -> Option<Kind> {
    if topic.ends_with("/compressed") {
        Some(Kind::Compressed)
    } else if topic.contains("image") {
        Some(Kind::Image)
    } else if topic.contains("robot") {
        Some(Kind::Point)
    } else {
        None
    }
}

fn parse_cdr(b: &[u8], kind: Kind) -> Option<Cdr> {
    let encap: [u8; 4] = b.get(0..4)?.try_into().ok()?;
    let mut r = CdrReader { b, pos: 4 };
    let sec = r.u32()?;
    let nanosec = r.u32()?;
    let frame_id = r.string()?;
    let body = match kind {
        Kind::Image => Body::Image {
            height: r.u32()?,
            width: r.u32()?,
            encoding: r.string()?,
            encoding_len: None,
            big_endian: r.u8()?,
            step: r.u32()?,
            data: r.bytes()?,
            data_len: None,
        },
        Kind::Compressed => Body::Compressed {
            format: r.string()?,
            format_len: None,
            data: r.bytes()?,
            data_len: None,
        },
        Kind::Point => Body::Point([r.f64()?, r.f64()?, r.f64()?]),
    };
    Some(Cdr {
        encap,
        sec,
        nanosec,
        frame_id,
        frame_id_len: None,
        body,
    })
}

struct CdrWriter(Vec<u8>);

impl CdrWriter {
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn string(&mut self, s: &[u8], len: Option<u32>) {
        self.u32(len.unwrap_or(s.len() as u32 + 1));
        self.0.extend_from_slice(s);
        self.0.push(0);
    }
    fn bytes(&mut self, s: &[u8], len: Option<u32>) {
        self.u32(len.unwrap_or(s.len() as u32));
        self.0.extend_from_slice(s);
    }
}

fn encode_cdr(c: &Cdr) -> Vec<u8> {
    let mut w = CdrWriter(c.encap.to_vec());
    w.u32(c.sec);
    w.u32(c.nanosec);
    w.string(&c.frame_id, c.frame_id_len);
    match &c.body {
        Body::Image {
            height,
            width,
            encoding,
            encoding_len,
            big_endian,
            step,
            data,
            data_len,
        } => {
            w.u32(*height);
            w.u32(*width);
            w.string(encoding, *encoding_len);
            w.0.push(*big_endian);
            w.u32(*step);
            w.bytes(data, *data_len);
        }
        Body::Compressed {
            format,
            format_len,
            data,
            data_len,
        } => {
            w.string(format, *format_len);
            w.bytes(data, *data_len);
        }
        Body::Point(p) => {
            for v in p {
                w.align(8);
                w.0.extend_from_slice(&v.to_bits().to_le_bytes());
            }
        }
    }
    w.0
}

fn lying_len(rng: &mut Rng, actual: usize) -> Option<u32> {
    let a = actual as u32;
    Some(match rng.below(4) {
        0 => a.wrapping_add(1),
        1 => a.wrapping_sub(1),
        _ => interesting_u32(rng),
    })
}

fn mutate_cdr(rng: &mut Rng, c: &mut Cdr) {
    match rng.below(10) {
        0 => {
            c.encap = *rng.pick(&[
                [0, 0, 0, 0],
                [0, 2, 0, 0],
                [0, 3, 0, 0],
                [1, 1, 0, 0],
                [0, 1, 0xff, 0xff],
            ]);
        }
        1 => {
            c.sec = *rng.pick(&[0, 0x7fff_ffff, 0x8000_0000, u32::MAX]);
            c.nanosec = *rng.pick(&[0, 999_999_999, 1_000_000_000, u32::MAX]);
        }
        2 => {
            if rng.one_in(2) {
                c.frame_id = odd_string(rng).into_bytes();
            } else {
                c.frame_id_len = lying_len(rng, c.frame_id.len() + 1);
            }
        }
        _ => match &mut c.body {
            Body::Image {
                height,
                width,
                encoding,
                encoding_len,
                big_endian,
                step,
                data,
                data_len,
            } => match rng.below(9) {
                8 => {
                    // Every size field at its largest: the size arithmetic overflows.
                    *height = u32::MAX - rng.below(2) as u32;
                    *width = u32::MAX - rng.below(2) as u32;
                    *step = u32::MAX - rng.below(2) as u32;
                }
                0 => *height = interesting_u32(rng),
                1 => *width = interesting_u32(rng),
                2 => std::mem::swap(height, width),
                3 => {
                    *step = match rng.below(4) {
                        0 => 0,
                        1 => width.wrapping_mul(3).wrapping_sub(1),
                        2 => width.wrapping_mul(3).wrapping_add(1),
                        _ => interesting_u32(rng),
                    }
                }
                4 => {
                    *encoding = rng
                        .pick(&["bgr8", "BGR8", "rgb8", "mono8", "rgb16", "rgba8", "", "yuv422"])
                        .as_bytes()
                        .to_vec();
                    if rng.one_in(3) {
                        *encoding_len = lying_len(rng, encoding.len() + 1);
                    }
                }
                5 => *big_endian = rng.byte(),
                6 => data.truncate(rng.below(data.len() + 1)),
                _ => *data_len = lying_len(rng, data.len()),
            },
            Body::Compressed {
                format,
                format_len,
                data,
                data_len,
            } => match rng.below(5) {
                0 => {
                    *format = rng
                        .pick(&["jpeg", "png", "tiff", "", "rgb8; jpeg compressed bgr8"])
                        .as_bytes()
                        .to_vec();
                    if rng.one_in(3) {
                        *format_len = lying_len(rng, format.len() + 1);
                    }
                }
                1 | 2 => havoc(rng, data, 4),
                3 => data.truncate(rng.below(data.len() + 1)),
                _ => *data_len = lying_len(rng, data.len()),
            },
            Body::Point(p) => p[rng.below(3)] = interesting_f64(rng),
        },
    }
}

// ---- tf2_msgs/msg/TFMessage ------------------------------------------------------

/// `/tf` or `/tf_static` (tf2_msgs/msg/TFMessage).
fn is_tf_topic(topic: &str) -> bool {
    topic == "/tf" || topic == "/tf_static" || topic.ends_with("/tf")
}

/// One `geometry_msgs/msg/TransformStamped`.
#[derive(Clone, Debug)]
struct TfEntry {
    sec: u32,
    nanosec: u32,
    parent: Vec<u8>,
    child: Vec<u8>,
    parent_len: Option<u32>,
    translation: [f64; 3],
    rotation: [f64; 4],
}

#[derive(Clone, Debug)]
struct Tf {
    encap: [u8; 4],
    count: Option<u32>,
    entries: Vec<TfEntry>,
}

fn parse_tf(b: &[u8]) -> Option<Tf> {
    let encap: [u8; 4] = b.get(0..4)?.try_into().ok()?;
    let mut r = CdrReader { b, pos: 4 };
    let n = r.u32()?;
    let mut entries = Vec::new();
    for _ in 0..n.min(64) {
        let sec = r.u32()?;
        let nanosec = r.u32()?;
        let parent = r.string()?;
        let child = r.string()?;
        let translation = [r.f64()?, r.f64()?, r.f64()?];
        let rotation = [r.f64()?, r.f64()?, r.f64()?, r.f64()?];
        entries.push(TfEntry {
            sec,
            nanosec,
            parent,
            child,
            parent_len: None,
            translation,
            rotation,
        });
    }
    Some(Tf {
        encap,
        count: None,
        entries,
    })
}

fn encode_tf(tf: &Tf) -> Vec<u8> {
    let mut w = CdrWriter(tf.encap.to_vec());
    w.u32(tf.count.unwrap_or(tf.entries.len() as u32));
    for e in &tf.entries {
        w.u32(e.sec);
        w.u32(e.nanosec);
        w.string(&e.parent, e.parent_len);
        w.string(&e.child, None);
        for v in e.translation.iter().chain(&e.rotation) {
            w.align(8);
            w.0.extend_from_slice(&v.to_bits().to_le_bytes());
        }
    }
    w.0
}

const FRAMES: &[&str] = &[
    "base_link",
    "tool0",
    "world",
    "elbow",
    "",
    "tool0\n",
    "base_link ",
    "BASE_LINK",
];

fn mutate_tf(rng: &mut Rng, tf: &mut Tf) {
    let n = tf.entries.len();
    match rng.below(9) {
        0 => tf.count = lying_len(rng, n),
        1 if n > 0 => {
            tf.entries.remove(rng.below(n));
        }
        2 if n > 0 => {
            let e = tf.entries[rng.below(n)].clone();
            tf.entries.insert(rng.below(n + 1), e);
        }
        3 => tf.encap = *rng.pick(&[[0, 0, 0, 0], [0, 2, 0, 0], [1, 1, 0, 0]]),
        _ if n > 0 => {
            let e = &mut tf.entries[rng.below(n)];
            match rng.below(7) {
                0 => e.translation[rng.below(3)] = interesting_f64(rng),
                1 => e.rotation[rng.below(4)] = interesting_f64(rng),
                2 => std::mem::swap(&mut e.parent, &mut e.child),
                3 => e.parent = rng.pick(FRAMES).as_bytes().to_vec(),
                4 => e.child = rng.pick(FRAMES).as_bytes().to_vec(),
                5 => e.parent_len = lying_len(rng, e.parent.len() + 1),
                _ => {
                    e.sec = *rng.pick(&[0, 0x7fff_ffff, 0x8000_0000, u32::MAX]);
                    e.nanosec = *rng.pick(&[0, 999_999_999, 1_000_000_000, u32::MAX]);
                }
            }
        }
        _ => {}
    }
}

// ---- map-valued records (metadata) ----------------------------------------------

fn read_str(b: &[u8], pos: &mut usize) -> Option<Vec<u8>> {
    let n = u32_at(b, *pos)? as usize;
    let s = b.get(*pos + 4..*pos + 4 + n)?.to_vec();
    *pos += 4 + n;
    Some(s)
}

fn write_str(out: &mut Vec<u8>, s: &[u8]) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s);
}

fn mutate_metadata(rng: &mut Rng, body: &mut Vec<u8>) {
    let mut pos = 0;
    let Some(name) = read_str(body, &mut pos) else { return };
    let Some(map_len) = u32_at(body, pos) else { return };
    pos += 4;
    let end = pos + map_len as usize;
    let mut entries = Vec::new();
    while pos < end {
        let (Some(k), Some(v)) = (read_str(body, &mut pos), read_str(body, &mut pos)) else {
            return;
        };
        entries.push((k, v));
    }
    match rng.below(6) {
        0..=2 if !entries.is_empty() => {
            let i = rng.below(entries.len());
            entries[i].1 = match rng.below(4) {
                0 => odd_string(rng).into_bytes(),
                1 => b"[[1,0,0],[0,1,0],[0,0,1e308]]".to_vec(),
                _ => rng.pick(NUMBER_TEXTS).as_bytes().to_vec(),
            };
        }
        3 if !entries.is_empty() => {
            entries.remove(rng.below(entries.len()));
        }
        4 => entries.push((b"markers".to_vec(), b"{\"end_effector\": 5}".to_vec())),
        _ => {
            let mut n = name.clone();
            n.push(b'x');
            let mut out = Vec::new();
            write_str(&mut out, &n);
            out.extend_from_slice(&body[name.len() + 4..]);
            *body = out;
            return;
        }
    }
    let mut map = Vec::new();
    for (k, v) in &entries {
        write_str(&mut map, k);
        write_str(&mut map, v);
    }
    let mut out = Vec::new();
    write_str(&mut out, &name);
    out.extend_from_slice(&(map.len() as u32).to_le_bytes());
    out.extend_from_slice(&map);
    *body = out;
}

// ---- mutations ---------------------------------------------------------------------

fn pick_record(rng: &mut Rng, m: &Mcap, op: Option<u8>) -> Option<(usize, Option<usize>)> {
    let refs: Vec<_> = all_records(m)
        .into_iter()
        .filter(|&at| {
            let r = match (&m.nodes[at.0], at.1) {
                (Node::Plain(r), _) => r,
                (Node::Chunk(c), Some(j)) => &c.inner[j],
                (Node::Chunk(_), None) => return false,
            };
            op.is_none_or(|o| r.op == o)
        })
        .collect();
    (!refs.is_empty()).then(|| *rng.pick(&refs))
}

/// Leaves the CRC of the chunk holding `at` as it was, or zero, or recomputed.
fn set_crc_mode(rng: &mut Rng, m: &mut Mcap, at: (usize, Option<usize>)) {
    let mode = *rng.pick(&[Crc::Valid, Crc::Valid, Crc::Valid, Crc::Zero, Crc::Stale]);
    if let Some(c) = chunk_of(m, at) {
        c.crc_mode = mode;
    }
}

fn mutate_structure(rng: &mut Rng, m: &mut Mcap) {
    match rng.below(12) {
        0 => {
            // A record's length field.
            if let Some(at) = pick_record(rng, m, None) {
                let actual = record_mut(m, at).map_or(0, |r| r.body.len() as u64);
                let v = match rng.below(3) {
                    0 => actual.wrapping_add(rng.range(1, 16) as u64),
                    1 => actual.saturating_sub(rng.range(1, 16) as u64),
                    _ => interesting_u64(rng),
                };
                if at.1.is_some() && rng.one_in(4) {
                    if let Some(c) = chunk_of(m, at) {
                        c.len = Some(v);
                    }
                } else {
                    if let Some(r) = record_mut(m, at) {
                        r.len = Some(v);
                    }
                    set_crc_mode(rng, m, at);
                }
            }
        }
        1 => {
            // A chunk header field.
            let chunks: Vec<usize> = (0..m.nodes.len())
                .filter(|&i| matches!(m.nodes[i], Node::Chunk(_)))
                .collect();
            if chunks.is_empty() {
                if let Some(at) = pick_record(rng, m, Some(OP_CHUNK))
                    && let Some(r) = record_mut(m, at)
                    && r.body.len() >= 28
                {
                    // A compressed chunk: its uncompressed size or CRC.
                    let at = *rng.pick(&[16usize, 24]);
                    let v = interesting_u64(rng).to_le_bytes();
                    let n = if at == 24 { 4 } else { 8 };
                    r.body[at..at + n].copy_from_slice(&v[..n]);
                }
                return;
            }
            let Node::Chunk(c) = &mut m.nodes[*rng.pick(&chunks)] else {
                return;
            };
            match rng.below(6) {
                0 => c.start = interesting_u64(rng),
                1 => c.end = interesting_u64(rng),
                2 => c.size = Some(interesting_u64(rng)),
                3 => c.crc_mode = if rng.one_in(2) { Crc::Zero } else { Crc::Stale },
                4 => c.compression = rng.pick(&["zstd", "lz4", "gzip", "bogus"]).as_bytes().to_vec(),
                _ => c.records_len = Some(interesting_u64(rng)),
            }
        }
        2 | 3 => {
            // Records duplicated, removed, swapped, moved.
            let Some(at) = pick_record(rng, m, None) else { return };
            let Some(rec) = record_mut(m, at).cloned() else { return };
            set_crc_mode(rng, m, at);
            match (at.1, &mut m.nodes[at.0]) {
                (Some(j), Node::Chunk(c)) => {
                    let n = c.inner.len();
                    match rng.below(4) {
                        0 => c.inner.insert(rng.below(n + 1), rec),
                        1 => {
                            c.inner.remove(j);
                        }
                        2 => c.inner.swap(j, rng.below(n)),
                        _ => {
                            let r = c.inner.remove(j);
                            c.inner.push(r);
                        }
                    }
                }
                _ => {
                    let n = m.nodes.len();
                    let node = m.nodes[at.0].clone();
                    match rng.below(4) {
                        0 => m.nodes.insert(rng.below(n + 1), node),
                        1 => {
                            m.nodes.remove(at.0);
                        }
                        2 => m.nodes.swap(at.0, rng.below(n)),
                        _ => {
                            let r = m.nodes.remove(at.0);
                            m.nodes.push(r);
                        }
                    }
                }
            }
        }
        4 => {
            // Message times, channel, sequence.
            let Some(at) = pick_record(rng, m, Some(OP_MESSAGE)) else {
                return;
            };
            set_crc_mode(rng, m, at);
            let Some(r) = record_mut(m, at) else { return };
            if r.body.len() < 22 {
                return;
            }
            match rng.below(4) {
                0 => r.body[6..14].copy_from_slice(&interesting_u64(rng).to_le_bytes()),
                1 => r.body[14..22].copy_from_slice(&interesting_u64(rng).to_le_bytes()),
                2 => r.body[0..2].copy_from_slice(&(rng.below(8) as u16).to_le_bytes()),
                _ => r.body[2..6].copy_from_slice(&interesting_u32(rng).to_le_bytes()),
            }
        }
        5..=8 => {
            // A CDR payload.
            let topics = topics(m);
            let Some(at) = pick_record(rng, m, Some(OP_MESSAGE)) else {
                return;
            };
            set_crc_mode(rng, m, at);
            let Some(r) = record_mut(m, at) else { return };
            let Some(ch) = u16_at(&r.body, 0) else { return };
            let topic = topics
                .iter()
                .find(|t| t.0 == ch)
                .map(|t| t.1.clone())
                .unwrap_or_default();
            let kind = kind_of(&topic);
            let split = 22.min(r.body.len());
            let head = r.body[..split].to_vec();
            let mut data = r.body[split..].to_vec();
            if is_tf_topic(&topic)
                && let Some(mut tf) = parse_tf(&data)
            {
                for _ in 0..rng.range(1, 3) {
                    mutate_tf(rng, &mut tf);
                }
                r.body = [head, encode_tf(&tf)].concat();
                return;
            }
            match kind.and_then(|k| parse_cdr(&data, k)) {
                Some(mut cdr) => {
                    for _ in 0..rng.range(1, 3) {
                        mutate_cdr(rng, &mut cdr);
                    }
                    data = encode_cdr(&cdr);
                    if rng.one_in(8) {
                        data.truncate(rng.below(data.len() + 1));
                    }
                }
                None => havoc(rng, &mut data, 3),
            }
            r.body = [head, data].concat();
        }
        9 => {
            // Channels and schemas.
            let op = if rng.one_in(3) { OP_SCHEMA } else { OP_CHANNEL };
            let Some(at) = pick_record(rng, m, Some(op)) else {
                return;
            };
            set_crc_mode(rng, m, at);
            let Some(r) = record_mut(m, at) else { return };
            let mut pos = 4;
            let Some(first) = read_str(&r.body, &mut pos) else {
                return;
            };
            let rest = r.body[pos..].to_vec();
            let new_first: Vec<u8> = match rng.below(3) {
                0 if op == OP_CHANNEL => rng
                    .pick(&[
                        "/stereo/left/image_raw",
                        "/stereo/right/image_raw",
                        "/stereo/left/image_raw/compressed",
                        "/stereo/right/image_raw/compressed",
                        "/robot/end_effector",
                    ])
                    .as_bytes()
                    .to_vec(),
                0 => rng
                    .pick(&[
                        "sensor_msgs/msg/Image",
                        "sensor_msgs/msg/CompressedImage",
                        "geometry_msgs/msg/PointStamped",
                    ])
                    .as_bytes()
                    .to_vec(),
                1 => odd_string(rng).into_bytes(),
                _ => first.clone(),
            };
            let mut body = r.body[..4].to_vec();
            if rng.one_in(3) {
                body[2..4].copy_from_slice(&(rng.below(5) as u16).to_le_bytes());
            }
            write_str(&mut body, &new_first);
            let mut rest = rest;
            if op == OP_CHANNEL && rng.one_in(3) {
                // The message encoding.
                let mut p = 0;
                if read_str(&rest, &mut p).is_some() {
                    let mut e = Vec::new();
                    write_str(&mut e, rng.pick(&["json", "CDR", "", "ros1"]).as_bytes());
                    e.extend_from_slice(&rest[p..]);
                    rest = e;
                }
            }
            body.extend_from_slice(&rest);
            r.body = body;
        }
        10 => {
            let Some(at) = pick_record(rng, m, Some(OP_METADATA)) else {
                return;
            };
            set_crc_mode(rng, m, at);
            if let Some(r) = record_mut(m, at) {
                mutate_metadata(rng, &mut r.body);
            }
        }
        _ => {
            // The truth attachment's bytes (CRC zeroed: not checked), or the file's end.
            if let Some(at) = pick_record(rng, m, Some(OP_ATTACHMENT))
                && rng.one_in(2)
                && let Some(r) = record_mut(m, at)
                && r.body.len() > 40
            {
                let n = r.body.len();
                let mut data = r.body[..n - 4].to_vec();
                let keep = data.len().min(64);
                let mut json = data.split_off(keep);
                havoc(rng, &mut json, 4);
                r.body = [data, json, vec![0; 4]].concat();
                return;
            }
            match rng.below(3) {
                0 => m.tail.clear(),
                1 => {
                    let n = m.nodes.len();
                    m.nodes.truncate(rng.below(n + 1));
                }
                _ => {
                    let n = rng.range(1, 40);
                    m.tail.extend_from_slice(&rng.bytes(n));
                }
            }
        }
    }
}

pub fn generate(rng: &mut Rng) -> Input {
    let base = rng.pick(&bases().files).clone();
    Input::Bytes(mutate(rng, base))
}

/// An MCAP file's bytes mutated as this target does (the other targets' MCAP files too):
/// 3 in 4 get 1 to 3 changes of the record structure, then 1 in 3 byte havoc; the rest
/// (1/4 · 2/3 = 1/6) is left as it was.
pub fn mutate(rng: &mut Rng, base: Vec<u8>) -> Vec<u8> {
    let mut bytes = match parse(&base) {
        Some(mut m) if !rng.one_in(4) => {
            for _ in 0..rng.range(1, 3) {
                mutate_structure(rng, &mut m);
            }
            serialize(&m)
        }
        _ => base,
    };
    if rng.one_in(3) {
        havoc(rng, &mut bytes, 4);
    }
    bytes
}

pub fn execute(input: &Input) -> Result<(), String> {
    let path = work_dir().join("case.mcap");
    std::fs::write(&path, input.bytes()).map_err(|e| e.to_string())?;
    let digest = input.digest();
    let read = read_through_with(&path, &Default::default())?;
    reach_read(read);
    if read.is_some()
        && digest.is_multiple_of(2)
        && run_pipeline_on(&path, stereoservo::config::AppConfig::default().stages())?
    {
        reach(4);
    }
    if digest % 32 == 5 {
        run_cli(["process".as_ref(), path.as_os_str()], Duration::from_secs(8))?;
    }
    Ok(())
}
