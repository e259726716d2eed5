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

/// A chunk's records, decompressed.
pub(crate) struct Chunk {
    data: Vec<u8>,
    at: usize,
}

impl Chunk {
    /// Decompresses a chunk record's body: its uncompressed size at most
    /// [`MAX_RECORD_BYTES`], the output exactly that size, its CRC (when set) matching.
    pub(crate) fn open(body: &[u8]) -> Result<Self, String> {
        let what = "chunk";
        let mut w = Walk::new(body);
        w.take(16, what)?; // message start and end times
        let size = w.u64(what)?;
        let crc = w.u32(what)?;
        let compression = String::from_utf8_lossy(w.prefixed32(what)?).into_owned();
        let records_len = w.u64(what)?;
        let records = w.take(records_len, what)?;
        let size = usize::try_from(size)
            .ok()
            .filter(|&n| n <= MAX_RECORD_BYTES)
            .ok_or_else(|| format!("chunk claims {size} uncompressed bytes, over the {MAX_RECORD_BYTES}-byte limit"))?;
        let data = match compression.as_str() {
            "" => records.to_vec(),
            "zstd" => {
                zstd::bulk::decompress(records, size).map_err(|e| format!("zstd chunk does not decompress: {e}"))?
            }
            "lz4" => {
                let mut out = Vec::with_capacity(size);
                lz4::Decoder::new(records)
                    .and_then(|d| d.take(size as u64 + 1).read_to_end(&mut out))
                    .map_err(|e| format!("lz4 chunk does not decompress: {e}"))?;
                out
            }
            other => return Err(format!("chunk compression {other:?} not supported (zstd, lz4 or none)")),
        };
        if data.len() != size {
            return Err(format!(
                "chunk holds {} bytes of records, not the {size} it claims",
                data.len()
            ));
        }
        if crc != 0 && crc32fast::hash(&data) != crc {
            return Err("chunk CRC does not match its records".into());
        }
        Ok(Chunk { data, at: 0 })
    }

    /// The opcode and byte range of the next record; `None` at the end of the chunk.
    pub(crate) fn next_record(&mut self) -> Option<Result<(u8, Range<usize>), String>> {
        let left = self.data.len() - self.at;
        if left == 0 {
            return None;
        }
        let head = match self.data.get(self.at..self.at + RECORD_HEAD) {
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
}
