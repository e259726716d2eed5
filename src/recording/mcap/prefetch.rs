//! The index pass's chunks read on a second thread: every other chunk of the file is
//! read, CRC-checked and decompressed by a helper while the pass reads the one before it,
//! so the pass (all of which runs before the first frame) takes about half the time on a
//! file of raw images, whose chunks are megabytes of pixels to copy and check.
//!
//! The helper walks the file's top-level records by their length prefixes alone and
//! takes the odd chunks (the second, the fourth, …); it hands each over, in order, through
//! a channel of one, so at most two of its chunks are in memory. It stops at the end of the
//! file, at a record it cannot walk past (the pass itself will say why there), or when the
//! pass hangs up.

use std::fs::File;
use std::io::{Seek, SeekFrom};
use std::os::unix::fs::FileExt;
use std::path::Path;

use crossbeam_channel::{Receiver, Sender, bounded};
use mcap::records::op;

use super::chunk::{Chunk, RECORD_HEAD, read_chunk};

/// A chunk the helper read: the offset of its record, and the chunk or why it is bad.
pub(crate) type Prefetched = (u64, Result<Chunk, String>);

/// The pass's end of the helper: the chunks it read, and the way back for their buffers.
pub(crate) struct Prefetch {
    chunks: Receiver<Prefetched>,
    buffers: Sender<Vec<u8>>,
}

impl Prefetch {
    /// Starts the helper on `path` (the file the pass reads, `file_len` long, from
    /// `start`) in `scope`.
    pub(crate) fn spawn<'s>(
        scope: &'s std::thread::Scope<'s, '_>,
        path: &Path,
        file_len: u64,
        start: u64,
    ) -> std::io::Result<Prefetch> {
        let file = File::open(path)?;
        let (chunk_tx, chunks) = bounded(1);
        let (buffers, buffer_rx) = bounded(2);
        scope.spawn(move || read_odd_chunks(&file, file_len, start, &chunk_tx, &buffer_rx));
        Ok(Prefetch { chunks, buffers })
    }

    /// The next chunk the helper read (the next odd chunk of the file), `None` when it
    /// has stopped.
    pub(crate) fn next(&self) -> Option<Prefetched> {
        self.chunks.recv().ok()
    }

    /// Gives a spent chunk buffer back to the helper (dropped when it has two).
    pub(crate) fn give(&self, buf: Vec<u8>) {
        let _ = self.buffers.try_send(buf);
    }
}

/// The helper: walks the top-level records from `at` and sends every odd chunk, read
/// and opened, until the file ends or the pass hangs up.
fn read_odd_chunks(file: &File, file_len: u64, mut at: u64, tx: &Sender<Prefetched>, spare: &Receiver<Vec<u8>>) {
    let mut ordinal = 0u64;
    while at + RECORD_HEAD as u64 <= file_len {
        let mut head = [0u8; RECORD_HEAD];
        if file.read_exact_at(&mut head, at).is_err() {
            return;
        }
        let (opcode, len) = (head[0], u64::from_le_bytes(head[1..].try_into().unwrap_or([0xff; 8])));
        let body_at = at + RECORD_HEAD as u64;
        if opcode == 0 || opcode == op::FOOTER || len > file_len - body_at {
            return;
        }
        if opcode == op::CHUNK {
            if !ordinal.is_multiple_of(2) {
                let buf = spare.try_recv().unwrap_or_default();
                let mut reader = file;
                let chunk = match reader.seek(SeekFrom::Start(body_at)) {
                    Ok(_) => read_chunk(reader, at, len, buf).0,
                    Err(e) => Err(format!("cannot seek to byte {body_at}: {e}")),
                };
                if tx.send((at, chunk)).is_err() {
                    return;
                }
            }
            ordinal += 1;
        }
        at = body_at + len;
    }
}
