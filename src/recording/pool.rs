//! Image buffers handed back once the pipeline is done with a frame, for the reader to
//! fill again.
//!
//! A raw image is megabytes. Allocated afresh for every message, its memory comes from
//! the system each time (the allocator gives freed blocks that size back), and touching
//! it costs a page fault every 4 KiB: on a raw-image MCAP that was a fifth of the reader's
//! time (docs/benchmarks.md, "Raw MCAP: buffers reused"). The pool holds a few spent
//! buffers, bounded in count and bytes, so memory stays bounded whatever the images.

use std::sync::{Arc, Mutex, PoisonError};

/// Buffers held at most: a pair in each of the pipeline's stages.
pub const MAX_POOLED_BUFFERS: usize = 64;

/// Bytes held at most, all buffers together (eight 1080p rgb8 images would be 50 MB).
pub const MAX_POOLED_BYTES: usize = 64 << 20;

/// Spent image buffers of one recording, shared by its reader and the pipeline's last
/// stage.
#[derive(Debug, Default)]
pub struct BufferPool {
    buffers: Mutex<Vec<Vec<u8>>>,
}

impl BufferPool {
    /// An empty pool.
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// An empty buffer with room for `len` bytes: a spent one when the pool has one.
    pub fn take(&self, len: usize) -> Vec<u8> {
        let spent = self.buffers.lock().unwrap_or_else(PoisonError::into_inner).pop();
        let mut buf = spent.unwrap_or_default();
        buf.clear();
        buf.reserve_exact(len);
        buf
    }

    /// Hands a spent buffer back; dropped when the pool is full.
    pub fn give(&self, buf: Vec<u8>) {
        let mut buffers = self.buffers.lock().unwrap_or_else(PoisonError::into_inner);
        let held: usize = buffers.iter().map(Vec::capacity).sum();
        if buffers.len() < MAX_POOLED_BUFFERS && held + buf.capacity() <= MAX_POOLED_BYTES {
            buffers.push(buf);
        }
    }

    /// Buffers held now, and their bytes.
    pub fn held(&self) -> (usize, usize) {
        let buffers = self.buffers.lock().unwrap_or_else(PoisonError::into_inner);
        (buffers.len(), buffers.iter().map(Vec::capacity).sum())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spent_buffer_is_handed_out_again_and_the_pool_stays_bounded() {
        let pool = BufferPool::new();
        let buf = pool.take(1000);
        assert!(buf.is_empty() && buf.capacity() >= 1000);
        let ptr = buf.as_ptr();
        pool.give(buf);
        let again = pool.take(500);
        assert_eq!(again.as_ptr(), ptr, "the spent buffer is reused");
        assert!(again.is_empty());
        for _ in 0..2 * MAX_POOLED_BUFFERS {
            pool.give(Vec::with_capacity(16));
        }
        assert_eq!(pool.held().0, MAX_POOLED_BUFFERS);
        let pool = BufferPool::new();
        pool.give(Vec::with_capacity(MAX_POOLED_BYTES));
        pool.give(Vec::with_capacity(1));
        assert_eq!(pool.held(), (1, MAX_POOLED_BYTES), "the byte bound holds");
    }
}
