//! [`DirectFile`]: a recording's file, written around the page cache.
//!
//! A 640×480 rgb8 camera at 50 Hz is 46 MB/s. Written through the page cache, the kernel's copy
//! of it into freshly allocated cache pages cost the recorder more than its whole remaining work
//! (half of its samples in `perf`, measured in docs/performance.md). With `O_DIRECT` the disk
//! reads the bytes straight from this buffer, and the recorder pays one copy into it.
//!
//! The MCAP writer appends, except that it goes back once a chunk to fill in the chunk's header.
//! The buffer holds the file from the last whole block written on: a chunk is written out when
//! the writer comes back to the end after filling in its header, so those fills land in the
//! buffer. One that lands before it (a chunk larger than the buffer) is written through the
//! page cache, as is the file's last partial block.

use std::fs::{File, OpenOptions};
use std::io::{self, Seek, SeekFrom, Write};
use std::os::unix::fs::{FileExt, OpenOptionsExt};
use std::path::Path;

/// The block `O_DIRECT` writes are aligned to: offsets, lengths and the buffer's address.
pub const BLOCK: usize = 4096;

/// Bytes the buffer holds: a default chunk (4 MiB) and its last frame fit with room.
pub const CAPACITY: usize = 8 << 20;

/// A file written with `O_DIRECT` from an aligned buffer, for [`crate::RecordWriter`]; where
/// the file system refuses `O_DIRECT` (tmpfs), written through the page cache from the same
/// buffer. Seeks back to bytes already written are written through the page cache.
pub struct DirectFile {
    /// The `O_DIRECT` handle, `None` once the file system refused it.
    direct: Option<File>,
    /// The page-cache handle on the same file.
    plain: File,
    /// `storage[start..start + CAPACITY]` is the buffer, `start` aligning it to [`BLOCK`].
    storage: Vec<u8>,
    start: usize,
    /// Bytes in the buffer: the file's bytes `written..written + len`.
    len: usize,
    /// Bytes of the file written from the buffer, a multiple of [`BLOCK`].
    written: u64,
    /// The write position.
    pos: u64,
}

impl DirectFile {
    /// Creates (or truncates) the file at `path`.
    pub fn create(path: &Path) -> io::Result<Self> {
        let plain = File::create(path)?;
        let direct = OpenOptions::new()
            .write(true)
            .custom_flags(libc::O_DIRECT)
            .open(path)
            .ok();
        let storage = vec![0; CAPACITY + BLOCK];
        let start = storage.as_ptr().align_offset(BLOCK);
        Ok(Self {
            direct,
            plain,
            storage,
            start,
            len: 0,
            written: 0,
            pos: 0,
        })
    }

    fn end(&self) -> u64 {
        self.written + self.len as u64
    }

    /// Writes the buffer's whole blocks out and keeps its last partial block.
    fn write_blocks(&mut self) -> io::Result<()> {
        let blocks = self.len / BLOCK * BLOCK;
        if blocks == 0 {
            return Ok(());
        }
        let bytes = &self.storage[self.start..self.start + blocks];
        let direct = match &self.direct {
            Some(direct) => match direct.write_all_at(bytes, self.written) {
                Ok(()) => true,
                // Opened, but not written so (some file systems): the page cache from here on.
                Err(e) if e.raw_os_error() == Some(libc::EINVAL) => false,
                Err(e) => return Err(e),
            },
            None => false,
        };
        if !direct {
            self.direct = None;
            self.plain.write_all_at(bytes, self.written)?;
        }
        let (start, len) = (self.start, self.len);
        self.storage.copy_within(start + blocks..start + len, start);
        self.len -= blocks;
        self.written += blocks as u64;
        Ok(())
    }
}

impl Write for DirectFile {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        if data.is_empty() {
            return Ok(0);
        }
        if self.pos < self.written {
            // Back before the buffer: through the page cache.
            let n = data.len().min((self.written - self.pos) as usize);
            self.plain.write_all_at(&data[..n], self.pos)?;
            self.pos += n as u64;
            return Ok(n);
        }
        if self.pos == self.end() && self.len == CAPACITY {
            self.write_blocks()?;
        }
        let at = (self.pos - self.written) as usize;
        let n = data.len().min(CAPACITY - at);
        let to = self.start + at;
        self.storage[to..to + n].copy_from_slice(&data[..n]);
        self.len = self.len.max(at + n);
        self.pos += n as u64;
        Ok(n)
    }

    /// Writes everything out: the whole blocks, and the last partial one through the page
    /// cache (kept in the buffer, to be written again whole).
    fn flush(&mut self) -> io::Result<()> {
        self.write_blocks()?;
        if self.len > 0 {
            self.plain.write_all_at(
                &self.storage[self.start..self.start + self.len],
                self.written,
            )?;
        }
        Ok(())
    }
}

impl Seek for DirectFile {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let target = match to {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::End(d) => self.end().checked_add_signed(d),
            SeekFrom::Current(d) => self.pos.checked_add_signed(d),
        };
        let target = target
            .filter(|&p| p <= self.end())
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "seek past the end"))?;
        // Back at the end from behind it: a chunk's header was filled in, the chunk is done.
        let chunk_done = self.pos < self.end() && target == self.end();
        self.pos = target;
        if chunk_done {
            self.write_blocks()?;
        }
        Ok(target)
    }
}

impl Drop for DirectFile {
    fn drop(&mut self) {
        // What was not flushed (a writer dropped without finish) still reaches the file.
        let _ = self.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// Numbers the test files of one test process.
    static NAMES: AtomicU64 = AtomicU64::new(0);

    /// What a [`DirectFile`] is asked to do.
    #[derive(Debug, Clone)]
    enum Op {
        Write(Vec<u8>),
        /// Back to a fraction of the length, as the MCAP writer does to fill in a header.
        Back(f64),
        End,
        Flush,
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            4 => (1usize..3 * BLOCK, any::<u8>()).prop_map(|(n, b)| Op::Write(vec![b; n])),
            1 => (1usize..3 << 20, any::<u8>()).prop_map(|(n, b)| Op::Write(vec![b; n])),
            2 => (0.0..=1.0f64).prop_map(Op::Back),
            2 => Just(Op::End),
            1 => Just(Op::Flush),
        ]
    }

    /// Runs `ops` on a [`DirectFile`] and on an in-memory cursor; the file must equal it.
    fn same_as_memory(ops: &[Op]) -> (Vec<u8>, Vec<u8>) {
        let dir = std::env::temp_dir().join(format!("uvs-direct-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a temporary folder");
        let path = dir.join(format!("{}.bin", NAMES.fetch_add(1, Ordering::Relaxed)));
        let mut memory = io::Cursor::new(Vec::new());
        {
            let mut file = DirectFile::create(&path).expect("created");
            for op in ops {
                match op {
                    Op::Write(bytes) => {
                        file.write_all(bytes).expect("written");
                        memory.write_all(bytes).expect("in memory");
                    }
                    Op::Back(f) => {
                        let to = (memory.get_ref().len() as f64 * f) as u64;
                        assert_eq!(file.seek(SeekFrom::Start(to)).expect("seek"), to);
                        memory.seek(SeekFrom::Start(to)).expect("seek");
                    }
                    Op::End => {
                        let end = memory.seek(SeekFrom::End(0)).expect("seek");
                        assert_eq!(file.seek(SeekFrom::End(0)).expect("seek"), end);
                    }
                    Op::Flush => file.flush().expect("flushed"),
                }
                assert_eq!(file.stream_position().expect("position"), memory.position());
            }
            file.flush().expect("flushed");
        }
        let on_disk = std::fs::read(&path).expect("read back");
        let _ = std::fs::remove_file(&path);
        (on_disk, memory.into_inner())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Appends, seeks back and overwrites, flushes: the file holds what memory holds.
        #[test]
        fn writes_what_a_cursor_holds(ops in prop::collection::vec(op(), 1..24)) {
            let (file, memory) = same_as_memory(&ops);
            prop_assert_eq!(file.len(), memory.len());
            prop_assert!(file == memory, "the file differs from memory");
        }
    }

    #[test]
    fn a_chunk_larger_than_the_buffer_has_its_header_filled_in_on_disk() {
        let ops = [
            Op::Write(vec![1; 100]),
            Op::Write(vec![2; CAPACITY + 3 * BLOCK + 7]),
            Op::Back(0.0),
            Op::Write(vec![9; 10]),
            Op::End,
            Op::Write(vec![3; 5]),
        ];
        let (file, memory) = same_as_memory(&ops);
        assert_eq!(file.len(), 100 + CAPACITY + 3 * BLOCK + 7 + 5);
        assert!(file == memory);
        assert_eq!(&file[..12], &[9, 9, 9, 9, 9, 9, 9, 9, 9, 9, 1, 1]);
    }

    #[test]
    fn a_seek_past_the_end_is_refused() {
        let path = std::env::temp_dir().join(format!("uvs-direct-past-{}", std::process::id()));
        let mut file = DirectFile::create(&path).expect("created");
        file.write_all(&[1; 10]).expect("written");
        assert!(file.seek(SeekFrom::Start(11)).is_err());
        assert_eq!(file.seek(SeekFrom::Current(-4)).expect("back"), 6);
        drop(file);
        assert_eq!(std::fs::read(&path).expect("read"), vec![1; 10]);
        let _ = std::fs::remove_file(&path);
    }
}
