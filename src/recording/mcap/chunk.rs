//! The parts of MCAP records the reader checks itself before anything is allocated from
//! them: chunks (decompressed here, with their sizes bounded and their CRC checked) and
//! the length prefixes of the records it parses.

use std::io::Read;
use std::ops::Range;

use mcap::records::{Record, op};

use super::scan::MAX_RECORD_BYTES;

/// Opcode and length prefix of every record.
pub(crate) const RECORD_HEAD: usize = 9;

/// A cursor over a record's bytes that checks every length against what is left.
struct Walk<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Walk<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Walk { bytes, at: 0 }
    }

    fn take(&mut self, n: u64, what: &str) -> Result<&'a [u8], String> {
        let left = self.bytes.len() - self.at;
        match usize::try_from(n) {
            Ok(n) if n <= left => {
                let s = &self.bytes[self.at..self.at + n];
                self.at += n;
                Ok(s)
            }
            _ => Err(format!(
                "{what} claims {n} bytes, but only {left} are left in its record"
            )),
        }
    }

    fn u32(&mut self, what: &str) -> Result<u32, String> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self, what: &str) -> Result<u64, String> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    /// A u32-prefixed string or byte array.
    fn prefixed32(&mut self, what: &str) -> Result<&'a [u8], String> {
        let n = self.u32(what)?;
        self.take(u64::from(n), what)
    }

    /// A string map: a u32 byte length, then key and value strings within it.
    fn map(&mut self, what: &str) -> Result<(), String> {
        let mut inner = Walk::new(self.prefixed32(what)?);
        while inner.at < inner.bytes.len() {
            inner.prefixed32(what)?;
            inner.prefixed32(what)?;
        }
        Ok(())
    }
}

/// Whether the reader needs records with this opcode (the rest are skipped unparsed).
pub(crate) fn needed(opcode: u8) -> bool {
    matches!(
        opcode,
        op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA | op::ATTACHMENT | op::DATA_END
    )
}

/// Parses a record the reader needs, after checking that every length prefix inside it
/// fits the record (the mcap crate would allocate a claimed string length before reading).
pub(crate) fn checked_parse(opcode: u8, data: &[u8]) -> Result<Record<'_>, String> {
    let mut w = Walk::new(data);
    let name = format!("record (opcode 0x{opcode:02x})");
    match opcode {
        op::SCHEMA => {
            w.take(2, &name)?;
            w.prefixed32(&name)?;
            w.prefixed32(&name)?;
            w.prefixed32(&name)?;
        }
        op::CHANNEL => {
            w.take(4, &name)?;
            w.prefixed32(&name)?;
            w.prefixed32(&name)?;
            w.map(&name)?;
        }
        op::METADATA => {
            w.prefixed32(&name)?;
            w.map(&name)?;
        }
        op::ATTACHMENT => {
            w.take(16, &name)?;
            w.prefixed32(&name)?;
            w.prefixed32(&name)?;
            let n = w.u64(&name)?;
            w.take(n, &name)?;
            w.take(4, &name)?;
        }
        _ => {}
    }
    mcap::parse_record(opcode, data).map_err(|e| format!("{name}: {e}"))
}

/// A chunk's records, decompressed: in place in the chunk's body when it is not
/// compressed (no copy), else in a buffer of their own.
pub(crate) struct Chunk {
    data: Vec<u8>,
    /// Where the records are in `data`.
    records: Range<usize>,
    /// Offset in `data` of the next record.
    at: usize,
    /// The file offset of `data[0]`, when the records are the file's bytes (not
    /// compressed).
    file_at: Option<u64>,
}

impl Chunk {
    /// Opens a chunk record's body, taken whole: its uncompressed size at most
    /// [`MAX_RECORD_BYTES`], the output exactly that size, its CRC (when set) matching.
    /// A compressed chunk hands its body back (`Err` and `Ok` alike) for the next read
    /// to reuse; an uncompressed one keeps it, and gives it back from [`Chunk::into_buffer`].
    /// `body_at` is the body's offset in the file.
    pub(crate) fn open(body: Vec<u8>, body_at: u64) -> (Result<Self, String>, Option<Vec<u8>>) {
        match Self::layout(&body) {
            Err(e) => (Err(e), Some(body)),
            Ok((compression, records, size, crc)) => {
                let (opened, spare) = match compression.as_str() {
                    "" => (
                        Ok(Chunk {
                            at: records.start,
                            data: body,
                            records,
                            file_at: Some(body_at),
                        }),
                        None,
                    ),
                    other => {
                        let decompressed = decompress(other, &body[records], size);
                        (
                            decompressed.map(|data| Chunk {
                                records: 0..data.len(),
                                data,
                                at: 0,
                                file_at: None,
                            }),
                            Some(body),
                        )
                    }
                };
                (opened.and_then(|c| c.checked(size, crc)), spare)
            }
        }
    }

    /// The compression, the records' range in `body`, and the uncompressed size and CRC
    /// the chunk claims.
    fn layout(body: &[u8]) -> Result<(String, Range<usize>, usize, u32), String> {
        let what = "chunk";
        let mut w = Walk::new(body);
        w.take(16, what)?; // message start and end times
        let size = w.u64(what)?;
        let crc = w.u32(what)?;
        let compression = String::from_utf8_lossy(w.prefixed32(what)?).into_owned();
        let records_len = w.u64(what)?;
        let from = w.at;
        w.take(records_len, what)?;
        let size = usize::try_from(size)
            .ok()
            .filter(|&n| n <= MAX_RECORD_BYTES)
            .ok_or_else(|| format!("chunk claims {size} uncompressed bytes, over the {MAX_RECORD_BYTES}-byte limit"))?;
        Ok((compression, from..w.at, size, crc))
    }

    /// The chunk, once its records are checked against the size and CRC it claims.
    fn checked(self, size: usize, crc: u32) -> Result<Self, String> {
        let records = &self.data[self.records.clone()];
        if records.len() != size {
            return Err(format!(
                "chunk holds {} bytes of records, not the {size} it claims",
                records.len()
            ));
        }
        if crc != 0 && crc32fast::hash(records) != crc {
            return Err("chunk CRC does not match its records".into());
        }
        Ok(self)
    }

    /// The chunk's buffer, for the next chunk's read to reuse.
    pub(crate) fn into_buffer(self) -> Vec<u8> {
        self.data
    }

    /// The opcode and byte range of the next record; `None` at the end of the chunk.
    pub(crate) fn next_record(&mut self) -> Option<Result<(u8, Range<usize>), String>> {
        let left = self.records.end - self.at;
        if left == 0 {
            return None;
        }
        let head = match self.data[..self.records.end].get(self.at..self.at + RECORD_HEAD) {
            Some(h) => h,
            None => return Some(Err(format!("chunk ends inside a record's prefix ({left} bytes left)"))),
        };
        let opcode = head[0];
        let mut len = [0u8; 8];
        len.copy_from_slice(&head[1..]);
        let len = u64::from_le_bytes(len);
        let body_left = (left - RECORD_HEAD) as u64;
        if opcode == 0 {
            return Some(Err("record with opcode 0x00 (reserved) inside a chunk".into()));
        }
        if len > body_left {
            return Some(Err(format!(
                "record (opcode 0x{opcode:02x}) inside a chunk claims {len} bytes, but only {body_left} are left in it"
            )));
        }
        let start = self.at + RECORD_HEAD;
        self.at = start + len as usize;
        Some(Ok((opcode, start..self.at)))
    }

    /// The bytes of a record returned by [`Chunk::next_record`].
    pub(crate) fn bytes(&self, range: Range<usize>) -> &[u8] {
        &self.data[range]
    }

    /// Where `bytes` (a part of this chunk's records) are in the file, when the chunk is
    /// not compressed.
    pub(crate) fn file_offset(&self, bytes: &[u8]) -> Option<u64> {
        let from = (bytes.as_ptr() as usize).checked_sub(self.data.as_ptr() as usize)?;
        let offset = self.file_at? + u64::try_from(from).ok()?;
        (from + bytes.len() <= self.data.len()).then_some(offset)
    }
}

/// Decompresses a chunk's records (zstd or lz4) to at most `size` bytes.
fn decompress(compression: &str, records: &[u8], size: usize) -> Result<Vec<u8>, String> {
    match compression {
        "zstd" => zstd::bulk::decompress(records, size).map_err(|e| format!("zstd chunk does not decompress: {e}")),
        "lz4" => {
            let mut out = Vec::with_capacity(size);
            lz4::Decoder::new(records)
                .and_then(|d| d.take(size as u64 + 1).read_to_end(&mut out))
                .map_err(|e| format!("lz4 chunk does not decompress: {e}"))?;
            Ok(out)
        }
        other => Err(format!("chunk compression {other:?} not supported (zstd, lz4 or none)")),
    }
}

/// Reads the body of the chunk record at `record_at` (`len` bytes, the rest of `reader`'s
/// record) into `buf`, without zeroing it first, and opens it ([`Chunk::open`], with the
/// buffer to reuse when the chunk does not keep it).
pub(crate) fn read_chunk(
    reader: impl Read,
    record_at: u64,
    len: u64,
    mut buf: Vec<u8>,
) -> (Result<Chunk, String>, Option<Vec<u8>>) {
    let n = match usize::try_from(len).ok().filter(|&n| n <= MAX_RECORD_BYTES) {
        Some(n) => n,
        None => {
            let e = mcap::McapError::RecordTooLarge { opcode: op::CHUNK, len };
            return (Err(e.to_string()), Some(buf));
        }
    };
    buf.clear();
    buf.reserve_exact(n);
    match reader.take(len).read_to_end(&mut buf) {
        Err(e) => (
            Err(format!("read error in the chunk at byte {record_at}: {e}")),
            Some(buf),
        ),
        Ok(got) if got < n => {
            let e = mcap::McapError::UnexpectedEof;
            (
                Err(format!("the file ends inside the chunk at byte {record_at}: {e}")),
                Some(buf),
            )
        }
        Ok(_) => Chunk::open(buf, record_at + RECORD_HEAD as u64),
    }
}
