//! Streaming the records of an MCAP file with every length bounded: by what is left of
//! the file, and by a fixed cap on any one record.
//!
//! The scanner feeds the mcap crate's sans-io reader one top-level record at a time, so it
//! knows where each record starts and can tell, for every message it hands out (inside a
//! chunk or not), the offset of the top-level record that holds it. That is what lets the
//! frames be read later by seeking straight to their record, in any order, holding nothing
//! else.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};

use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::chunk::{Chunk, RECORD_HEAD, checked_parse, needed, read_chunk};
use super::prefetch::Prefetch;

/// Size of each read from the file.
const READ_SIZE: usize = 256 * 1024;

/// The largest record accepted, top-level or inside a chunk (a raw 4K RGB image is 25 MB).
/// A record claiming more is damage, not data: reading stops there.
pub(crate) const MAX_RECORD_BYTES: usize = 64 << 20;

/// Where a record sits in the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Loc {
    /// Which file of the recording (a rosbag2 folder has several, in order), from 0.
    pub(crate) file: u32,
    /// Byte offset of the top-level record (a chunk, or the message itself) that holds it.
    pub(crate) record_offset: u64,
    /// Index, among all message records of the file in file order, of the first message
    /// in that top-level record.
    pub(crate) first_message: usize,
    /// Index of this record among all message records, when it is one (else the index the
    /// next message will have).
    pub(crate) message: usize,
    /// Where a message's data is in the file, when it is in an uncompressed chunk: what
    /// lets a raw image be read straight into its buffer ([`MessageFetcher::read_image_at`]).
    pub(crate) data_at: Option<std::num::NonZeroU64>,
}

/// Where the scanner is among the records, and how many it has seen.
struct Tally {
    /// The top-level record being read.
    record_start: u64,
    /// Message records handed out so far, counting from the first message of the record
    /// the scanner started at.
    messages: usize,
    /// The index of the first message of the top-level record being read.
    first_message: usize,
    /// Records seen (top-level and inside chunks): more than the file has bytes is a
    /// decompression bomb, not data.
    records: u64,
    file_len: u64,
    /// Which file of the recording this is.
    file: u32,
}

impl Tally {
    /// Counts one more record and says where it is (counting it as a message when it is
    /// one); too many records for the file's size is an error.
    fn count(&mut self, opcode: u8) -> Result<Loc, String> {
        self.records += 1;
        if self.records > self.file_len {
            return Err(format!(
                "more records than the file has bytes ({}): a decompression bomb, not data",
                self.file_len
            ));
        }
        let loc = Loc {
            file: self.file,
            record_offset: self.record_start,
            first_message: self.first_message,
            message: self.messages,
            data_at: None,
        };
        if opcode == op::MESSAGE {
            self.messages += 1;
        }
        Ok(loc)
    }
}

/// Streams the records of an MCAP file (chunks flattened) from a top-level record on.
pub(crate) struct Scanner {
    file: File,
    file_len: u64,
    reader: LinearReader,
    /// Offset of the next byte to feed the reader.
    pos: u64,
    /// The end offset of the top-level record being fed.
    record_end: u64,
    tally: Tally,
    /// The footer has been fed: nothing more is read.
    after_footer: bool,
    /// The chunk being read, decompressed: its records come before the next top-level one.
    chunk: Option<Chunk>,
    /// The last chunk's buffer, which the next chunk is read into (no fresh pages, no
    /// zeroing: a raw image chunk is megabytes).
    spare: Vec<u8>,
    /// Chunks met so far (their ordinal picks who reads them).
    chunks_seen: u64,
    /// The helper that reads the odd chunks ahead, if any.
    prefetch: Option<Prefetch>,
}

impl Scanner {
    /// A scanner at the first record of file number `file_index` of the recording (just
    /// after the magic), whose first message is message 0.
    pub(crate) fn start(file: File, file_len: u64, file_index: u32) -> Result<Self, String> {
        Self::at(file, file_len, file_index, mcap::MAGIC.len() as u64, 0)
    }

    /// A scanner at the top-level record at `offset` of file number `file_index`, whose
    /// first message has index `first_message`.
    pub(crate) fn at(
        mut file: File,
        file_len: u64,
        file_index: u32,
        offset: u64,
        first_message: usize,
    ) -> Result<Self, String> {
        file.seek(SeekFrom::Start(offset))
            .map_err(|e| format!("cannot seek to byte {offset}: {e}"))?;
        // Chunks come out whole and are decompressed here, with their sizes bounded.
        let options = LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_emit_chunks(true)
            .with_record_length_limit(MAX_RECORD_BYTES);
        Ok(Scanner {
            file,
            file_len,
            reader: LinearReader::new_with_options(options),
            pos: offset,
            record_end: offset,
            tally: Tally {
                record_start: offset,
                messages: first_message,
                first_message,
                records: 0,
                file_len,
                file: file_index,
            },
            after_footer: false,
            chunk: None,
            spare: Vec::new(),
            chunks_seen: 0,
            prefetch: None,
        })
    }

    /// Which file of the recording it reads.
    pub(crate) fn file_index(&self) -> u32 {
        self.tally.file
    }

    /// Index the next message handed out will have.
    pub(crate) fn next_message(&self) -> usize {
        self.tally.messages
    }

    /// Offset of the next byte the scanner will read.
    pub(crate) fn position(&self) -> u64 {
        self.pos
    }

    /// Offset of the top-level record being read.
    pub(crate) fn record_offset(&self) -> u64 {
        self.tally.record_start
    }

    /// Starts the next top-level record: reads its opcode and length, checks the length
    /// against what is left of the file, and feeds the prefix to the reader.
    fn begin_record(&mut self) -> Result<(), String> {
        let left = self.file_len.saturating_sub(self.pos);
        if left < RECORD_HEAD as u64 {
            // Not even a record prefix: feed what there is and let the reader say it is cut.
            self.tally.record_start = self.pos;
            self.record_end = self.file_len.max(self.pos);
            return Ok(());
        }
        let mut head = [0u8; RECORD_HEAD];
        self.file
            .read_exact(&mut head)
            .map_err(|e| format!("read error at byte {}: {e}", self.pos))?;
        let opcode = head[0];
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&head[1..]);
        let len = u64::from_le_bytes(len_bytes);
        let body_left = left - RECORD_HEAD as u64;
        if opcode == 0 {
            return Err(format!("record with opcode 0x00 (reserved) at byte {}", self.pos));
        }
        if len > body_left {
            return Err(format!(
                "record (opcode 0x{opcode:02x}) at byte {} claims {len} bytes, but only {body_left} are left in the file",
                self.pos
            ));
        }
        self.tally.record_start = self.pos;
        self.record_end = self.pos + RECORD_HEAD as u64 + len;
        self.tally.first_message = self.tally.messages;
        self.after_footer = opcode == op::FOOTER;
        if opcode == op::CHUNK {
            return self.read_chunk(len);
        }
        self.reader.insert(RECORD_HEAD).copy_from_slice(&head);
        self.reader.notify_read(RECORD_HEAD);
        self.pos += RECORD_HEAD as u64;
        Ok(())
    }

    /// Reads the body of the chunk record whose prefix was just read (`len` bytes, checked
    /// against the file) straight into the spare buffer, past the record reader (which
    /// would copy it into its own buffer, zeroed first, and then out again), and opens it;
    /// every other chunk comes from the prefetching helper instead, when there is one.
    fn read_chunk(&mut self, len: u64) -> Result<(), String> {
        let at = self.tally.record_start;
        self.pos = self.record_end;
        let ordinal = self.chunks_seen;
        self.chunks_seen += 1;
        if !ordinal.is_multiple_of(2)
            && let Some(prefetch) = &self.prefetch
        {
            match prefetch.next() {
                Some((offset, chunk)) if offset == at => {
                    self.file
                        .seek(SeekFrom::Start(self.record_end))
                        .map_err(|e| format!("cannot seek to byte {}: {e}", self.record_end))?;
                    self.chunk = Some(chunk?);
                    return Ok(());
                }
                // The helper stopped or walked elsewhere (the file changed?): read on alone.
                _ => self.prefetch = None,
            }
        }
        let body = std::mem::take(&mut self.spare);
        let (opened, spare) = read_chunk(&mut self.file, at, len, body);
        if let Some(spare) = spare {
            self.spare = spare;
        }
        self.chunk = Some(opened?);
        Ok(())
    }

    /// Feeds the reader up to `need` more bytes (at least one read's worth, never past the
    /// current top-level record); at the end of the file (or after the footer), EOF.
    fn feed(&mut self, need: usize) -> Result<(), String> {
        if self.pos == self.record_end {
            if self.after_footer || self.pos >= self.file_len {
                self.reader.notify_read(0);
                return Ok(());
            }
            return self.begin_record();
        }
        let left = usize::try_from(self.record_end - self.pos).unwrap_or(usize::MAX);
        let buf = self.reader.insert(need.max(READ_SIZE).min(left));
        let n = loop {
            match self.file.read(buf) {
                Ok(n) => break n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(format!("read error at byte {}: {e}", self.pos)),
            }
        };
        self.reader.notify_read(n);
        self.pos += n as u64;
        if n == 0 {
            // The file is shorter than it was: mark the record as ended.
            self.record_end = self.pos;
        }
        Ok(())
    }

    /// Ends the chunk being read, keeping its buffer for the next one.
    fn finish_chunk(&mut self) {
        let Some(chunk) = self.chunk.take() else { return };
        let buf = chunk.into_buffer();
        // The helper's chunks go back to it, the scanner's own to its spare.
        match &self.prefetch {
            Some(prefetch) if self.chunks_seen.is_multiple_of(2) => prefetch.give(buf),
            _ => self.spare = buf,
        }
    }

    /// Lets `prefetch` read every other chunk ahead (the index pass, from the start of
    /// the file).
    pub(crate) fn with_prefetch(mut self, prefetch: Prefetch) -> Self {
        self.prefetch = Some(prefetch);
        self
    }

    /// Hands the next record the reader needs (schemas, channels, messages, metadata,
    /// attachments, data end) to `f` with where it is; `None` at the end of the file, `Err`
    /// when the file is cut or damaged there.
    pub(crate) fn next_with<T>(&mut self, f: impl FnOnce(Record<'_>, Loc) -> T) -> Option<Result<T, String>> {
        loop {
            // The records of the chunk being read come first.
            if let Some(chunk) = self.chunk.as_mut() {
                match chunk.next_record() {
                    None => self.finish_chunk(),
                    Some(Err(e)) => {
                        self.finish_chunk();
                        return Some(Err(e));
                    }
                    Some(Ok((opcode, range))) => {
                        let loc = match self.tally.count(opcode) {
                            Ok(loc) => loc,
                            Err(e) => return Some(Err(e)),
                        };
                        if needed(opcode) {
                            let Some(chunk) = self.chunk.as_ref() else { continue };
                            return Some(checked_parse(opcode, chunk.bytes(range)).map(|r| {
                                let data_at = match &r {
                                    Record::Message { data, .. } => chunk.file_offset(data),
                                    _ => None,
                                };
                                let data_at = data_at.and_then(std::num::NonZeroU64::new);
                                f(r, Loc { data_at, ..loc })
                            }));
                        }
                    }
                }
                continue;
            }
            match self.reader.next_event()? {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    if let Err(e) = self.feed(need) {
                        return Some(Err(e));
                    }
                }
                // Chunks never reach the reader (see `read_chunk`).
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    let loc = match self.tally.count(opcode) {
                        Ok(loc) => loc,
                        Err(e) => return Some(Err(e)),
                    };
                    if needed(opcode) {
                        return Some(checked_parse(opcode, data).map(|r| f(r, loc)));
                    }
                }
                Err(e) => return Some(Err(e.to_string())),
            }
        }
    }
}

/// Cursors kept open at once: two follow the left and the right images when a file holds
/// them in separate runs; a third serves a message out of place without losing either.
const MAX_CURSORS: usize = 3;

/// How far a cursor reads on (skipping what it passes) rather than seeking afresh.
const SKIP_BYTES: u64 = 4 << 20;

/// Reads single messages by location, holding nothing but a few open cursors (in all,
/// whatever the number of files) — so memory does not depend on the length of the
/// recording or on the order of its messages.
pub(crate) struct MessageFetcher {
    /// The recording's files and their lengths, in order.
    files: Vec<(std::path::PathBuf, u64)>,
    /// Open cursors, each with the tick it was last used at.
    cursors: Vec<(Scanner, u64)>,
    tick: u64,
    /// Cursors opened so far (each one a seek).
    opened: usize,
    /// The file raw images were last read from directly, open.
    direct: Option<(u32, File)>,
}

/// Bytes read for the head of a raw image message (its fields before the pixels): more
/// than any ordinary frame id and encoding take. A longer head is read the ordinary way.
const IMAGE_HEAD_BYTES: usize = 512;

impl MessageFetcher {
    /// A fetcher over the recording's files (each with its length when opened), in order.
    pub(crate) fn new(files: Vec<(std::path::PathBuf, u64)>) -> Self {
        MessageFetcher {
            files,
            cursors: Vec::new(),
            tick: 0,
            opened: 0,
            direct: None,
        }
    }

    /// A cursor that can reach message `at` by reading on, else a new one at its record
    /// (replacing the least recently used when all are taken).
    fn cursor_for(&mut self, at: Loc) -> Result<usize, String> {
        let reaches = |s: &Scanner| {
            s.file_index() == at.file
                && s.next_message() <= at.message
                && s.record_offset() <= at.record_offset
                && at.record_offset <= s.position().saturating_add(SKIP_BYTES)
        };
        let best = self
            .cursors
            .iter()
            .enumerate()
            .filter(|(_, (s, _))| reaches(s))
            .max_by_key(|(_, (s, _))| s.next_message())
            .map(|(k, _)| k);
        if let Some(k) = best {
            return Ok(k);
        }
        let (path, file_len) = self
            .files
            .get(at.file as usize)
            .ok_or_else(|| format!("no file number {} in the recording", at.file))?;
        let file = File::open(path).map_err(|e| format!("cannot open {} again: {e}", path.display()))?;
        let scanner = Scanner::at(file, *file_len, at.file, at.record_offset, at.first_message)?;
        self.opened += 1;
        if self.cursors.len() < MAX_CURSORS {
            self.cursors.push((scanner, self.tick));
            return Ok(self.cursors.len() - 1);
        }
        let lru = (0..self.cursors.len()).min_by_key(|&k| self.cursors[k].1).unwrap_or(0);
        self.cursors[lru] = (scanner, self.tick);
        Ok(lru)
    }

    /// Cursors open now, and opened in all.
    #[cfg(test)]
    pub(crate) fn cursors(&self) -> (usize, usize) {
        (self.cursors.len(), self.opened)
    }

    /// Reads the raw image whose message data the index pass saw at byte `at` of file
    /// `file` (`len` bytes, in an uncompressed chunk) straight into a buffer of `pool`: its
    /// head is read and decoded as the index pass decoded it, then its pixels with one read,
    /// with no chunk buffer between. The chunk's CRC was checked by the index pass and is
    /// not checked again. Any surprise is an `Err`, and the caller reads the message the
    /// ordinary way ([`Self::fetch`]), which says what is wrong.
    pub(crate) fn read_image_at(
        &mut self,
        file: u32,
        at: u64,
        len: u32,
        pool: &crate::recording::BufferPool,
    ) -> Result<crate::recording::ros2::Image, String> {
        let (path, file_len) = self
            .files
            .get(file as usize)
            .ok_or_else(|| format!("no file number {file} in the recording"))?;
        if at.saturating_add(u64::from(len)) > *file_len {
            return Err("past the end of the file as opened".into());
        }
        if !matches!(&self.direct, Some((open, _)) if *open == file) {
            let f = File::open(path).map_err(|e| format!("cannot open {} again: {e}", path.display()))?;
            self.direct = Some((file, f));
        }
        let Some((_, f)) = self.direct.as_mut() else {
            return Err("no file open".into());
        };
        let mut head = [0u8; IMAGE_HEAD_BYTES];
        let head = &mut head[..(len as usize).min(IMAGE_HEAD_BYTES)];
        f.seek(SeekFrom::Start(at)).map_err(|e| e.to_string())?;
        f.read_exact(head).map_err(|e| e.to_string())?;
        let (prefix, pixels) = crate::recording::ros2::ImagePrefix::decode(head)?;
        if pixels.end > len as usize {
            return Err("its pixels run past the message".into());
        }
        let mut buf = pool.take(pixels.len());
        f.seek(SeekFrom::Start(at + pixels.start as u64))
            .map_err(|e| e.to_string())?;
        let got = f
            .take(pixels.len() as u64)
            .read_to_end(&mut buf)
            .map_err(|e| e.to_string())?;
        if got != pixels.len() {
            return Err("the file is shorter than it was".into());
        }
        Ok(prefix.into_image(buf))
    }

    /// Hands the data of message `at` to `f`.
    pub(crate) fn fetch<T>(&mut self, at: Loc, f: impl FnOnce(&[u8]) -> T) -> Result<T, String> {
        self.tick += 1;
        let k = self.cursor_for(at)?;
        self.cursors[k].1 = self.tick;
        let mut f = Some(f);
        let outcome = loop {
            let scanner = &mut self.cursors[k].0;
            let got = scanner.next_with(|record, loc| match record {
                Record::Message { data, .. } if loc.message == at.message => f.take().map(|f| f(&data)),
                _ => None,
            });
            match got {
                Some(Ok(Some(value))) => break Ok(value),
                Some(Ok(None)) if scanner.next_message() <= at.message => {}
                Some(Ok(None)) => break Err("the file reads differently now (changed since it was opened?)".into()),
                Some(Err(e)) => break Err(format!("the file reads differently now: {e}")),
                None => break Err("the file ended before it".into()),
            }
        };
        if outcome.is_err() {
            self.cursors.swap_remove(k);
        }
        outcome
    }
}
