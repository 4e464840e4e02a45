//! Input files as bytes without a copy: a regular file is memory-mapped, anything else (a pipe,
//! a device, an empty file) is read.
//!
//! Mapping spares the copy from the page cache into the process and the fresh pages it would
//! fill: the parser reads the cached file directly. A mapped file must not shrink while it is
//! read; the files mapped here are an input the user named for one command, or an upload the
//! server has just written to its own temporary folder.

use std::ops::Deref;
use std::path::Path;

/// The bytes of a file, mapped or read.
pub enum FileBytes {
    /// A read-only map of a regular file.
    Mapped(memmap2::Mmap),
    /// The bytes read whole.
    Read(Vec<u8>),
}

impl Deref for FileBytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        match self {
            FileBytes::Mapped(m) => m,
            FileBytes::Read(v) => v,
        }
    }
}

/// The bytes of the file at `path`.
///
/// # Errors
/// The file cannot be opened or read.
pub fn read(path: &Path) -> std::io::Result<FileBytes> {
    let file = std::fs::File::open(path)?;
    let meta = file.metadata()?;
    if meta.is_file() && meta.len() > 0 {
        // SAFETY: the map is read-only and lives no longer than this value. The one hazard is
        // the file shrinking under it (reads past the new end fault); the module doc says
        // which files are mapped and why that does not happen to them.
        let map = unsafe { memmap2::Mmap::map(&file)? };
        return Ok(FileBytes::Mapped(map));
    }
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(&mut &file, &mut bytes)?;
    Ok(FileBytes::Read(bytes))
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_file_reads_the_same_mapped_or_not() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        std::fs::write(&path, b"t,id,x,y,z\n0,1,0,0,0\n").unwrap();
        let bytes = super::read(&path).unwrap();
        assert!(matches!(bytes, super::FileBytes::Mapped(_)));
        assert_eq!(&*bytes, b"t,id,x,y,z\n0,1,0,0,0\n");
        std::fs::write(&path, b"").unwrap();
        assert!(super::read(&path).unwrap().is_empty());
        assert!(super::read(&dir.path().join("missing")).is_err());
    }
}
