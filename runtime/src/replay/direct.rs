//! An append-only file written around the page cache: whole blocks (64 KiB
//! to 1 MiB) from a page-aligned buffer with `O_DIRECT`, the last partial
//! block through the page cache when the file is finished.
//!
//! Why: a buffered write only copies into the page cache; the kernel's
//! writeback threads then pay for the pages again, off the writer's books.
//! A direct write pays for its I/O itself, in the writer's thread, where
//! the recorder's cost is measured, and mostly per call (extent mapping,
//! the virtio doorbell), so blocks are large: on the 2-core VM
//! (`perf stat dd oflag=direct`) 0.88 ms of CPU per MB in 64 KiB blocks,
//! 0.42 in 256 KiB, 0.32 in 1 MiB, against 0.53 for the buffered copy alone.
//! Where the file system refuses `O_DIRECT` (tmpfs) or a block (a device
//! with a larger logical block), it writes buffered: the same bytes.
//!
//! ```
//! # fn main() -> std::io::Result<()> {
//! use selftrig_runtime::replay::direct::{DirectAppend, MIN_BLOCK};
//! let path = std::env::temp_dir().join(format!("selftrig-direct-doc-{}", std::process::id()));
//! std::fs::write(&path, b"head:")?;
//! let mut f = DirectAppend::open(&path, MIN_BLOCK)?;
//! f.write_all(&[7u8; 100_000])?;
//! f.finish()?;
//! let bytes = std::fs::read(&path)?;
//! assert_eq!(bytes.len(), 5 + 100_000);
//! assert_eq!(&bytes[..5], b"head:");
//! std::fs::remove_file(&path)?;
//! # Ok(()) }
//! ```

use std::fs::{File, OpenOptions};
use std::io;
use std::os::unix::fs::{FileExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

/// The smallest block: 64 KiB, about 20 Commands.
pub const MIN_BLOCK: usize = 64 * 1024;

/// The largest block: 1 MiB, where a direct write's cost per byte levels off.
pub const MAX_BLOCK: usize = 1024 * 1024;

/// `O_DIRECT`'s alignment of buffer, offset and length: a page covers
/// every logical block size in use.
const ALIGN: usize = 4096;

#[repr(C, align(4096))]
struct Page([u8; ALIGN]);

/// An append-only file written in aligned blocks (module docs).
pub struct DirectAppend {
    /// Opened with `O_DIRECT` when `direct`.
    file: File,
    direct: bool,
    path: PathBuf,
    /// The block, page-aligned.
    pages: Box<[Page]>,
    /// Bytes of `pages` in use.
    len: usize,
    /// The file offset of `pages`' first byte (page-aligned).
    offset: u64,
}

impl DirectAppend {
    /// Open `path` to append to what it holds (a record file's header) in
    /// blocks of `block` bytes (clamped to [`MIN_BLOCK`]..=[`MAX_BLOCK`],
    /// whole pages): the head's last partial page is read into the buffer
    /// and rewritten with the first block, so every direct write stays
    /// aligned.
    pub fn open(path: &Path, block: usize) -> io::Result<Self> {
        let head = std::fs::read(path)?;
        let offset = head.len() / ALIGN * ALIGN;
        let pages = block.clamp(MIN_BLOCK, MAX_BLOCK).div_ceil(ALIGN);
        let mut pages: Box<[Page]> = (0..pages).map(|_| Page([0; ALIGN])).collect();
        let kept = &head[offset..];
        bytes_mut(&mut pages)[..kept.len()].copy_from_slice(kept);
        let (file, direct) = match OpenOptions::new().write(true).custom_flags(libc::O_DIRECT).open(path) {
            Ok(f) => (f, true),
            Err(_) => (OpenOptions::new().write(true).open(path)?, false),
        };
        Ok(Self {
            file,
            direct,
            path: path.to_path_buf(),
            pages,
            len: kept.len(),
            offset: offset as u64,
        })
    }

    /// Whether blocks go around the page cache (false: refused, buffered).
    pub fn is_direct(&self) -> bool {
        self.direct
    }

    /// Append `bytes`; a write(2) per full block, nothing allocated.
    pub fn write_all(&mut self, mut bytes: &[u8]) -> io::Result<()> {
        while !bytes.is_empty() {
            let block = std::mem::size_of_val(&*self.pages);
            let n = (block - self.len).min(bytes.len());
            bytes_mut(&mut self.pages)[self.len..self.len + n].copy_from_slice(&bytes[..n]);
            self.len += n;
            bytes = &bytes[n..];
            if self.len == block {
                self.write_block()?;
            }
        }
        Ok(())
    }

    fn write_block(&mut self) -> io::Result<()> {
        let written = self.file.write_all_at(bytes(&self.pages), self.offset);
        match written {
            // Refused for this file system or device: buffered from here on.
            Err(e) if self.direct && e.raw_os_error() == Some(libc::EINVAL) => {
                self.file = OpenOptions::new().write(true).open(&self.path)?;
                self.direct = false;
                self.file.write_all_at(bytes(&self.pages), self.offset)?;
            }
            other => other?,
        }
        self.offset += std::mem::size_of_val(&*self.pages) as u64;
        self.len = 0;
        Ok(())
    }

    /// Write the last partial block (through the page cache: its length
    /// is not aligned) and close the file.
    pub fn finish(mut self) -> io::Result<()> {
        self.write_tail()
    }

    fn write_tail(&mut self) -> io::Result<()> {
        if self.len == 0 {
            return Ok(());
        }
        let tail = &bytes(&self.pages)[..self.len];
        if self.direct {
            OpenOptions::new()
                .write(true)
                .open(&self.path)?
                .write_all_at(tail, self.offset)?;
        } else {
            self.file.write_all_at(tail, self.offset)?;
        }
        self.len = 0;
        Ok(())
    }
}

impl Drop for DirectAppend {
    /// Dropped unfinished (an error on the way): what was appended is
    /// still written, as a `BufWriter` would.
    fn drop(&mut self) {
        let _ = self.write_tail();
    }
}

fn bytes(pages: &[Page]) -> &[u8] {
    // SAFETY: Page is repr(C) plain bytes without padding; the slice covers
    // exactly the pages' memory.
    unsafe { std::slice::from_raw_parts(pages.as_ptr().cast::<u8>(), std::mem::size_of_val(pages)) }
}

fn bytes_mut(pages: &mut [Page]) -> &mut [u8] {
    // SAFETY: as `bytes`, borrowed mutably.
    unsafe { std::slice::from_raw_parts_mut(pages.as_mut_ptr().cast::<u8>(), std::mem::size_of_val(pages)) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh file path of this test process (removed when dropped).
    struct Scratch(PathBuf);

    impl Scratch {
        fn new(name: &str) -> Self {
            Self(std::env::temp_dir().join(format!("selftrig-direct-{}-{name}", std::process::id())))
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }

    const BLOCK: usize = MIN_BLOCK;

    fn roundtrip(head: usize, chunks: &[usize]) {
        roundtrip_in(BLOCK, head, chunks);
    }

    fn roundtrip_in(block: usize, head: usize, chunks: &[usize]) {
        let scratch = Scratch::new(&format!("{block}-{head}-{}", chunks.len()));
        let path = &scratch.0;
        let mut want: Vec<u8> = (0..head).map(|i| (i * 7 % 251) as u8).collect();
        std::fs::write(path, &want).unwrap();
        let mut f = DirectAppend::open(path, block).unwrap();
        for (k, &n) in chunks.iter().enumerate() {
            let chunk: Vec<u8> = (0..n).map(|i| ((i + k * 13) % 253) as u8).collect();
            f.write_all(&chunk).unwrap();
            want.extend_from_slice(&chunk);
        }
        f.finish().unwrap();
        assert_eq!(
            std::fs::read(path).unwrap(),
            want,
            "block {block}, head {head}, chunks {chunks:?}"
        );
    }

    #[test]
    fn appends_exactly_what_it_was_given_whatever_the_boundaries() {
        roundtrip(0, &[]);
        roundtrip(5, &[]);
        roundtrip(333, &[3000; 50]);
        roundtrip(4096, &[BLOCK]);
        roundtrip(4097, &[BLOCK - 1, 1, 2, BLOCK * 3 + 17]);
        roundtrip(BLOCK + 100, &[10, 200_000]);
        roundtrip_in(MAX_BLOCK, 700, &[MAX_BLOCK, 5, 2 * MAX_BLOCK + 3]);
        // Not a whole number of pages: rounded up, still exact.
        roundtrip_in(MIN_BLOCK + 10, 1, &[MIN_BLOCK + 10, MIN_BLOCK * 2]);
    }

    #[test]
    fn dropped_unfinished_it_still_writes_what_it_was_given() {
        let scratch = Scratch::new("dropped");
        let path = &scratch.0;
        std::fs::write(path, b"h").unwrap();
        {
            let mut f = DirectAppend::open(path, BLOCK).unwrap();
            f.write_all(&[1u8; 70_000]).unwrap();
        }
        assert_eq!(std::fs::read(path).unwrap().len(), 70_001);
    }
}
