//! Fixed-size binary records in a named temporary file, read back in reverse. Memory stays
//! bounded by the read block, whatever the run length.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static SPILL_SERIAL: AtomicU64 = AtomicU64::new(0);

/// An append-only file of `record_bytes`-sized records.
#[derive(Debug)]
pub struct Spill {
    path: PathBuf,
    writer: BufWriter<File>,
    record_bytes: usize,
    count: u64,
    /// Keep the file when dropped (after a freeze, the thawed smoother owns it).
    keep: bool,
    /// A reverse read moved the file position: seek to the end before appending.
    reposition: bool,
}

impl Spill {
    /// A new empty spill file in `dir`.
    pub fn create(dir: &Path, tag: &str, record_bytes: usize) -> std::io::Result<Self> {
        let serial = SPILL_SERIAL.fetch_add(1, Ordering::Relaxed);
        let path = dir.join(format!("pignav-{tag}-{}-{serial}.bin", std::process::id()));
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)?;
        Ok(Self {
            path,
            writer: BufWriter::with_capacity(1 << 20, file),
            record_bytes,
            count: 0,
            keep: false,
            reposition: false,
        })
    }

    /// Reopens a spill file holding at least `count` records (thaw); later ones are cut.
    pub fn reopen(path: &Path, record_bytes: usize, count: u64) -> std::io::Result<Self> {
        let file = OpenOptions::new().read(true).write(true).open(path)?;
        let need = count * record_bytes as u64;
        if file.metadata()?.len() < need {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                format!("{}: holds fewer than {count} records", path.display()),
            ));
        }
        file.set_len(need)?;
        let mut writer = BufWriter::with_capacity(1 << 20, file);
        writer.seek(SeekFrom::End(0))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            record_bytes,
            count,
            keep: false,
            reposition: false,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
    pub fn len(&self) -> u64 {
        self.count
    }
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }
    pub fn keep_on_drop(&mut self) {
        self.keep = true;
    }

    pub fn push(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        debug_assert_eq!(bytes.len(), self.record_bytes);
        if self.reposition {
            self.writer.seek(SeekFrom::End(0))?;
            self.reposition = false;
        }
        self.writer.write_all(bytes)?;
        self.count += 1;
        Ok(())
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.writer.flush()
    }

    /// Empties the file (the stretch was published).
    pub fn clear(&mut self) -> std::io::Result<()> {
        self.writer.flush()?;
        let f = self.writer.get_mut();
        f.set_len(0)?;
        f.seek(SeekFrom::Start(0))?;
        self.count = 0;
        Ok(())
    }

    /// Records `first..self.len()` newest first, read in blocks of `block` records.
    pub fn reverse(&mut self, first: u64, block: usize) -> std::io::Result<ReverseReader<'_>> {
        self.writer.flush()?;
        self.reposition = true;
        let end = self.count;
        Ok(ReverseReader {
            file: self.writer.get_mut(),
            record_bytes: self.record_bytes,
            first,
            next_end: end,
            block: block.max(1),
            buf: Vec::new(),
            in_buf: 0,
        })
    }
}

impl Drop for Spill {
    fn drop(&mut self) {
        if !self.keep {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Iterates spilled records from the newest back to `first`.
#[derive(Debug)]
pub struct ReverseReader<'a> {
    file: &'a mut File,
    record_bytes: usize,
    first: u64,
    /// One past the last record not yet loaded.
    next_end: u64,
    block: usize,
    buf: Vec<u8>,
    /// Records of `buf` not yet returned.
    in_buf: usize,
}

impl ReverseReader<'_> {
    /// The next older record's bytes, or `None` past `first`.
    pub fn next_record(&mut self) -> std::io::Result<Option<&[u8]>> {
        if self.in_buf == 0 {
            if self.next_end <= self.first {
                return Ok(None);
            }
            let start = self.next_end.saturating_sub(self.block as u64).max(self.first);
            let n = (self.next_end - start) as usize;
            self.buf.resize(n * self.record_bytes, 0);
            self.file
                .seek(SeekFrom::Start(start * self.record_bytes as u64))?;
            self.file.read_exact(&mut self.buf)?;
            self.in_buf = n;
            self.next_end = start;
        }
        self.in_buf -= 1;
        let at = self.in_buf * self.record_bytes;
        Ok(Some(&self.buf[at..at + self.record_bytes]))
    }
}
