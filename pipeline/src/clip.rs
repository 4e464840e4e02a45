//! The stereo clip archive (README, "Input formats"): a zip or a tar (optionally gzip-compressed)
//! holding `rig.json`, `left/NNNNNN.png|jpg` and `right/NNNNNN.png|jpg`, optionally
//! `frames.csv` and `truth.json`, opened as a [`Clip`] (read through once and checked) whose
//! images are read back one at a time from where they lie.
//!
//! Archives are untrusted. Every entry name is checked (no absolute path, no `..`, no
//! backslash or drive), links are refused, and the entry count, each entry's size, the total
//! size and the compression ratio are capped while reading: the sizes counted are the bytes
//! actually read, never the sizes the headers declare.

use std::collections::BTreeMap;
use std::io::{Cursor, Read, Seek, SeekFrom, Write as _};
use std::sync::Arc;

use crate::stereo::{Rig, RigError};
use crate::truth::{Truth, TruthError};

/// Caps on what an archive may hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClipLimits {
    /// Most entries (files, folders and anything else).
    pub max_entries: usize,
    /// Largest entry, bytes uncompressed.
    pub max_entry_bytes: u64,
    /// Largest total, bytes uncompressed.
    pub max_total_bytes: u64,
    /// Largest ratio of uncompressed to compressed bytes, checked once an entry (zip) or the
    /// whole stream (gzip) passes [`RATIO_FLOOR`] bytes.
    pub max_ratio: u64,
    /// Most pixels in a frame (`rig.json`'s width × height).
    pub max_frame_pixels: u64,
}

/// Below this many uncompressed bytes the compression ratio is not checked: small, very regular
/// files (a blank frame) compress far beyond any bomb's ratio without being a danger.
pub const RATIO_FLOOR: u64 = 1 << 20;

impl Default for ClipLimits {
    /// 100 000 entries (an hour of 15 fps stereo and more), 64 MiB per entry, 8 GiB in all,
    /// a ratio of 200 (PNG and JPEG frames barely compress; a bomb compresses by thousands),
    /// frames of 16.8 million pixels (4096 × 4096).
    fn default() -> Self {
        ClipLimits {
            max_entries: 100_000,
            max_entry_bytes: 64 << 20,
            max_total_bytes: 8 << 30,
            max_ratio: 200,
            max_frame_pixels: DEFAULT_MAX_FRAME_PIXELS,
        }
    }
}

/// Default of [`ClipLimits::max_frame_pixels`].
pub const DEFAULT_MAX_FRAME_PIXELS: u64 = 4096 * 4096;

/// One stereo pair: its images' names and where they lie (read them with [`Clip::images`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ClipFrame {
    /// The frame number (`NNNNNN` of the file names).
    pub index: u64,
    /// Its time, seconds (from `frames.csv`, else index / fps).
    pub t: f64,
    /// The left image's entry name.
    pub left_entry: String,
    left: Place,
    /// The right image's entry name.
    pub right_entry: String,
    right: Place,
}

/// A stereo clip, read and checked: the rig, the truth files and the frames' places; the
/// images stay in the archive until [`Clip::images`] reads them.
#[derive(Clone)]
pub struct Clip {
    /// The rig.
    pub rig: Rig,
    /// The pairs, by frame number.
    pub frames: Vec<ClipFrame>,
    /// The truth, when the archive holds one.
    pub truth: Option<Truth>,
    /// The true positions (`truth_tracks.csv`, labeled `t,id,x,y,z`), when the archive holds
    /// them: the tracking is then scored against them.
    pub truth_tracks: Option<crate::Tracks>,
    store: Store,
    /// [`ClipLimits::max_entry_bytes`], kept when images are read back.
    entry_cap: u64,
}

impl std::fmt::Debug for Clip {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Clip")
            .field("rig", &self.rig)
            .field("frames", &self.frames.len())
            .field("truth", &self.truth.is_some())
            .field("truth_tracks", &self.truth_tracks.is_some())
            .finish_non_exhaustive()
    }
}

/// Why an archive was refused. Every variant about an entry names it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClipError {
    /// Neither zip, tar nor gzip.
    #[error("not a zip, tar or gzip archive")]
    NotAnArchive,
    /// The archive's structure is broken.
    #[error("the archive is damaged: {0}")]
    Damaged(String),
    /// An entry name that could land outside the extraction root.
    #[error("entry {entry:?}: its path leaves the archive's root")]
    PathEscape {
        /// The name as stored.
        entry: String,
    },
    /// A symbolic or hard link.
    #[error("entry {entry:?}: links are not accepted")]
    Link {
        /// The name.
        entry: String,
    },
    /// More entries than [`ClipLimits::max_entries`].
    #[error("more than {limit} entries")]
    TooManyEntries {
        /// The cap.
        limit: usize,
    },
    /// An entry larger than [`ClipLimits::max_entry_bytes`].
    #[error("entry {entry:?}: larger than {limit} bytes")]
    EntryTooLarge {
        /// The name.
        entry: String,
        /// The cap.
        limit: u64,
    },
    /// More than [`ClipLimits::max_total_bytes`] in all.
    #[error("more than {limit} bytes in all")]
    TooLarge {
        /// The cap.
        limit: u64,
    },
    /// Compressed beyond [`ClipLimits::max_ratio`]: a decompression bomb.
    #[error("entry {entry:?}: compressed more than {limit} to 1")]
    Ratio {
        /// The name (or the archive, for a gzip stream).
        entry: String,
        /// The cap.
        limit: u64,
    },
    /// No `rig.json` at the root.
    #[error("no rig.json at the archive's root")]
    MissingRig,
    /// `rig.json` is wrong.
    #[error(transparent)]
    Rig(#[from] RigError),
    /// A file in `left/` or `right/` not named `NNNNNN.png`, `.jpg` or `.jpeg`.
    #[error("entry {entry:?}: frames are named left/NNNNNN.png (or .jpg)")]
    FrameName {
        /// The name.
        entry: String,
    },
    /// A frame on one side only.
    #[error("entry {entry:?}: frame {index} has no {missing} image")]
    Unpaired {
        /// The image that has no partner.
        entry: String,
        /// The frame number.
        index: u64,
        /// `left` or `right`.
        missing: &'static str,
    },
    /// No frames at all.
    #[error("the archive holds no frames (left/ and right/)")]
    NoFrames,
    /// `frames.csv` is wrong.
    #[error("frames.csv: line {line}: {detail}")]
    FramesCsv {
        /// 1-based line.
        line: usize,
        /// What is wrong.
        detail: String,
    },
    /// `truth.json` is wrong.
    #[error("truth.json: {0}")]
    Truth(#[from] TruthError),
    /// The archive could not be read (a file's read failed), or a tar.gz could not be
    /// decompressed into its temporary file.
    #[error("reading the archive: {0}")]
    Read(String),
    /// `truth_tracks.csv` is wrong (or has rows without ids).
    #[error("truth_tracks.csv: {0}")]
    TruthTracks(String),
    /// An image that does not decode.
    #[error("entry {entry:?}: not a readable PNG or JPEG image: {detail}")]
    Image {
        /// The name.
        entry: String,
        /// What the decoder said.
        detail: String,
    },
    /// An image whose size differs from the rig's.
    #[error("entry {entry:?}: {width}×{height} pixels, but rig.json says {rig_width}×{rig_height}")]
    ImageSize {
        /// The name.
        entry: String,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// The rig's width.
        rig_width: u32,
        /// The rig's height.
        rig_height: u32,
    },
    /// Frames larger than [`ClipLimits::max_frame_pixels`].
    #[error(
        "rig.json: frames of {width}×{height} pixels are over the limit of {limit} pixels per frame"
    )]
    FrameTooLarge {
        /// The rig's width.
        width: u32,
        /// The rig's height.
        height: u32,
        /// The limit.
        limit: u64,
    },
}

/// An entry name made safe, or why it is not: `None` for a folder.
fn clean_name(raw: &str) -> Result<Option<String>, ClipError> {
    let escape = || ClipError::PathEscape {
        entry: raw.to_string(),
    };
    if raw.contains('\\') || raw.contains('\0') || raw.starts_with('/') || raw.contains(':') {
        return Err(escape());
    }
    let mut parts = Vec::new();
    for part in raw.split('/') {
        match part {
            "" | "." => {}
            ".." => return Err(escape()),
            p => parts.push(p),
        }
    }
    if raw.ends_with('/') || parts.is_empty() {
        return Ok(None);
    }
    Ok(Some(parts.join("/")))
}

/// Counts and caps while an archive is read.
struct Budget {
    limits: ClipLimits,
    entries: usize,
    total: u64,
}

impl Budget {
    fn entry(&mut self) -> Result<(), ClipError> {
        self.entries += 1;
        if self.entries > self.limits.max_entries {
            return Err(ClipError::TooManyEntries {
                limit: self.limits.max_entries,
            });
        }
        Ok(())
    }

    /// Reads an entry whole into `bytes`, capped; the count is of bytes read, whatever a header
    /// said.
    fn read(
        &mut self,
        name: &str,
        reader: &mut dyn Read,
        bytes: &mut Vec<u8>,
    ) -> Result<(), ClipError> {
        let cap = self.limits.max_entry_bytes;
        read_capped(name, reader, cap, bytes)?;
        self.total += bytes.len() as u64;
        if self.total > self.limits.max_total_bytes {
            return Err(ClipError::TooLarge {
                limit: self.limits.max_total_bytes,
            });
        }
        Ok(())
    }

    fn ratio(&self, entry: &str, uncompressed: u64, compressed: u64) -> Result<(), ClipError> {
        if uncompressed > RATIO_FLOOR && uncompressed / compressed.max(1) > self.limits.max_ratio {
            return Err(ClipError::Ratio {
                entry: entry.to_string(),
                limit: self.limits.max_ratio,
            });
        }
        Ok(())
    }
}

/// Reads `reader` to its end into `bytes` (cleared first), refusing more than `cap` bytes.
fn read_capped(
    name: &str,
    reader: &mut dyn Read,
    cap: u64,
    bytes: &mut Vec<u8>,
) -> Result<(), ClipError> {
    bytes.clear();
    reader
        .take(cap + 1)
        .read_to_end(bytes)
        .map_err(|e| ClipError::Damaged(format!("entry {name:?}: {e}")))?;
    if bytes.len() as u64 > cap {
        return Err(ClipError::EntryTooLarge {
            entry: name.to_string(),
            limit: cap,
        });
    }
    Ok(())
}

/// A reader that counts the bytes taken from it (the compressed side of a gzip stream).
struct Counted<R> {
    inner: R,
    count: std::rc::Rc<std::cell::Cell<u64>>,
}

impl<R: Read> Read for Counted<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.set(self.count.get() + n as u64);
        Ok(n)
    }
}

/// Bytes an archive is read from, at any offset and from any thread: a file (read where it
/// lies, so that memory does not grow with the clip) or bytes already in memory.
pub trait ArchiveBytes: Send + Sync {
    /// The length, bytes.
    ///
    /// # Errors
    /// The length cannot be read (a file's metadata).
    fn size(&self) -> std::io::Result<u64>;

    /// Reads up to `buf.len()` bytes at `offset`; the count read, 0 at the end.
    ///
    /// # Errors
    /// The bytes cannot be read.
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> std::io::Result<usize>;

    /// Reads at `offset` until `buf` is full or the end; the count read (short only at the end).
    ///
    /// # Errors
    /// The bytes cannot be read.
    fn read_full_at(&self, offset: u64, buf: &mut [u8]) -> std::io::Result<usize> {
        let mut n = 0;
        while n < buf.len() {
            match self.read_at(offset + n as u64, &mut buf[n..]) {
                Ok(0) => break,
                Ok(k) => n += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        Ok(n)
    }
}

impl ArchiveBytes for Vec<u8> {
    fn size(&self) -> std::io::Result<u64> {
        Ok(self.len() as u64)
    }

    fn read_at(&self, offset: u64, buf: &mut [u8]) -> std::io::Result<usize> {
        let start = usize::try_from(offset)
            .unwrap_or(usize::MAX)
            .min(self.len());
        let n = buf.len().min(self.len() - start);
        buf[..n].copy_from_slice(&self[start..start + n]);
        Ok(n)
    }
}

impl ArchiveBytes for std::fs::File {
    fn size(&self) -> std::io::Result<u64> {
        Ok(self.metadata()?.len())
    }

    #[cfg(unix)]
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> std::io::Result<usize> {
        std::os::unix::fs::FileExt::read_at(self, buf, offset)
    }

    #[cfg(windows)]
    fn read_at(&self, offset: u64, buf: &mut [u8]) -> std::io::Result<usize> {
        std::os::windows::fs::FileExt::seek_read(self, buf, offset)
    }
}

/// A cursor over [`ArchiveBytes`]: cheap to clone, each clone with its own position.
#[derive(Clone)]
struct At {
    bytes: Arc<dyn ArchiveBytes>,
    pos: u64,
    len: u64,
}

impl At {
    fn new(bytes: Arc<dyn ArchiveBytes>) -> Result<At, ClipError> {
        let len = bytes.size().map_err(|e| ClipError::Read(e.to_string()))?;
        Ok(At { bytes, pos: 0, len })
    }
}

impl Read for At {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let left = usize::try_from(self.len.saturating_sub(self.pos)).unwrap_or(usize::MAX);
        let take = buf.len().min(left);
        let n = self.bytes.read_at(self.pos, &mut buf[..take])?;
        self.pos += n as u64;
        Ok(n)
    }
}

impl Seek for At {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        let pos = match to {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::End(d) => self.len.checked_add_signed(d),
            SeekFrom::Current(d) => self.pos.checked_add_signed(d),
        };
        self.pos = pos.ok_or_else(|| {
            std::io::Error::new(std::io::ErrorKind::InvalidInput, "seek before the start")
        })?;
        Ok(self.pos)
    }
}

/// A reader that writes every byte taken from it to a file: the decompressed tar of a
/// tar.gz, kept so that its images can be read where they lie afterwards. The file's offsets
/// are the stream's.
struct Spool<R> {
    inner: R,
    file: std::fs::File,
    /// Why writing the file failed, told apart from a damaged archive.
    failed: std::rc::Rc<std::cell::RefCell<Option<String>>>,
}

impl<R: Read> Read for Spool<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        if let Err(e) = self.file.write_all(&buf[..n]) {
            let why = format!("writing the decompressed archive to a temporary file: {e}");
            *self.failed.borrow_mut() = Some(why.clone());
            return Err(std::io::Error::other(why));
        }
        Ok(n)
    }
}

/// Where an image lies in the archive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Place {
    /// The zip entry with this index.
    Zip(usize),
    /// `len` bytes at `offset` of the tar (the decompressed one, for a tar.gz).
    Tar { offset: u64, len: u64 },
}

/// An image entry found while the archive was read: where it lies, and its size as its header
/// declares it (or why the header did not read).
struct Found {
    place: Place,
    size: Result<(u32, u32), String>,
}

/// What reading an archive through once gives: the small files whole, the images by place.
struct Scanned {
    small: BTreeMap<String, Vec<u8>>,
    images: BTreeMap<String, Found>,
    store: Store,
}

/// How the images are read back.
#[derive(Clone)]
enum Store {
    Zip(zip::ZipArchive<At>),
    Tar(Arc<dyn ArchiveBytes>),
}

/// Files outside `left/` and `right/` the clip reads; any other is skipped.
const SMALL_FILES: [&str; 4] = ["rig.json", "truth.json", "frames.csv", "truth_tracks.csv"];

/// Keeps what an entry of clean name `name`, read into `data`, is to the clip.
fn keep(
    small: &mut BTreeMap<String, Vec<u8>>,
    images: &mut BTreeMap<String, Found>,
    name: String,
    data: &[u8],
    place: Place,
) {
    if SMALL_FILES.contains(&name.as_str()) {
        small.insert(name, data.to_vec());
    } else if name.starts_with("left/") || name.starts_with("right/") {
        let size = dimensions(data);
        images.insert(name, Found { place, size });
    }
}

/// Reads the archive through once, within the limits: every entry's name checked, its bytes
/// counted, the small files kept and the images' places noted. A tar.gz is decompressed into a
/// temporary file as it is read, so that its images can be read back where they lie.
fn scan(bytes: Arc<dyn ArchiveBytes>, limits: ClipLimits) -> Result<Scanned, ClipError> {
    let mut budget = Budget {
        limits,
        entries: 0,
        total: 0,
    };
    let mut small = BTreeMap::new();
    let mut images = BTreeMap::new();
    let mut head = [0u8; 512];
    let head_len = bytes
        .read_full_at(0, &mut head)
        .map_err(|e| ClipError::Read(e.to_string()))?;
    let head = &head[..head_len];
    let at = At::new(bytes.clone())?;
    let mut data = Vec::new();
    if head.starts_with(b"PK\x03\x04") || head.starts_with(b"PK\x05\x06") {
        let mut zip = zip::ZipArchive::new(at).map_err(|e| ClipError::Damaged(e.to_string()))?;
        for i in 0..zip.len() {
            budget.entry()?;
            let mut file = zip
                .by_index(i)
                .map_err(|e| ClipError::Damaged(e.to_string()))?;
            let raw = file
                .name()
                .map_err(|e| ClipError::Damaged(e.to_string()))?
                .to_string();
            let Some(name) = clean_name(&raw)? else {
                continue;
            };
            if file.is_symlink() {
                return Err(ClipError::Link { entry: raw });
            }
            if file.is_dir() {
                continue;
            }
            let compressed = file.compressed_size();
            budget.read(&raw, &mut file, &mut data)?;
            budget.ratio(&raw, data.len() as u64, compressed)?;
            drop(file);
            keep(&mut small, &mut images, name, &data, Place::Zip(i));
        }
        return Ok(Scanned {
            small,
            images,
            store: Store::Zip(zip),
        });
    }
    let gz = head.starts_with(b"\x1f\x8b");
    if !gz && head.get(257..262) != Some(b"ustar") {
        return Err(ClipError::NotAnArchive);
    }
    let compressed = std::rc::Rc::new(std::cell::Cell::new(0u64));
    let failed = std::rc::Rc::new(std::cell::RefCell::new(None::<String>));
    let (reader, spool): (Box<dyn Read>, Option<std::fs::File>) = if gz {
        let file = tempfile::tempfile().map_err(|e| {
            ClipError::Read(format!(
                "creating a temporary file for the decompressed archive: {e}"
            ))
        })?;
        let copy = file
            .try_clone()
            .map_err(|e| ClipError::Read(e.to_string()))?;
        let gunzip = flate2::read::GzDecoder::new(Counted {
            inner: std::io::BufReader::with_capacity(1 << 16, at),
            count: compressed.clone(),
        });
        let spooled = Spool {
            inner: gunzip,
            file: copy,
            failed: failed.clone(),
        };
        (
            Box::new(std::io::BufReader::with_capacity(1 << 16, spooled)),
            Some(file),
        )
    } else {
        (
            Box::new(std::io::BufReader::with_capacity(1 << 16, at)),
            None,
        )
    };
    // A spool that could not be written is told apart from a damaged archive.
    let or_spool = |e: ClipError| failed.borrow().clone().map_or(e, ClipError::Read);
    let tar_error = |e: std::io::Error| or_spool(ClipError::Damaged(e.to_string()));
    let mut tar = tar::Archive::new(reader);
    let list = tar.entries().map_err(tar_error)?;
    for entry in list {
        budget.entry()?;
        let mut entry = entry.map_err(tar_error)?;
        let raw = String::from_utf8_lossy(&entry.path_bytes()).into_owned();
        let kind = entry.header().entry_type();
        let Some(name) = clean_name(&raw)? else {
            continue;
        };
        if kind.is_symlink() || kind.is_hard_link() {
            return Err(ClipError::Link { entry: raw });
        }
        if !kind.is_file() {
            continue;
        }
        let offset = entry.raw_file_position();
        budget.read(&raw, &mut entry, &mut data).map_err(or_spool)?;
        if gz {
            budget.ratio("the gzip stream", budget.total, compressed.get())?;
        }
        let place = Place::Tar {
            offset,
            len: data.len() as u64,
        };
        keep(&mut small, &mut images, name, &data, place);
    }
    let store = match spool {
        // Every image read is in the spool: the stream is written as it is taken.
        Some(file) => Store::Tar(Arc::new(file)),
        None => Store::Tar(bytes),
    };
    Ok(Scanned {
        small,
        images,
        store,
    })
}

/// The frame number and side of a frame entry; `None` for an entry outside `left/` and
/// `right/`.
fn frame_of(name: &str) -> Result<Option<(&'static str, u64)>, ClipError> {
    let (side, file) = match name.split_once('/') {
        Some(("left", f)) => ("left", f),
        Some(("right", f)) => ("right", f),
        _ => return Ok(None),
    };
    let bad = || ClipError::FrameName {
        entry: name.to_string(),
    };
    let (stem, ext) = file.rsplit_once('.').ok_or_else(bad)?;
    let ext = ext.to_ascii_lowercase();
    if !matches!(ext.as_str(), "png" | "jpg" | "jpeg")
        || stem.is_empty()
        || !stem.bytes().all(|b| b.is_ascii_digit())
    {
        return Err(bad());
    }
    Ok(Some((side, stem.parse().map_err(|_| bad())?)))
}

fn frame_times(csv: &[u8]) -> Result<BTreeMap<u64, f64>, ClipError> {
    let text = std::str::from_utf8(csv).map_err(|_| ClipError::FramesCsv {
        line: 1,
        detail: "not UTF-8".into(),
    })?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = line.trim();
        if line.is_empty() || (line_no == 1 && line.replace(' ', "") == "frame,t") {
            continue;
        }
        let err = |detail: String| ClipError::FramesCsv {
            line: line_no,
            detail,
        };
        let (f, t) = line
            .split_once(',')
            .ok_or_else(|| err("expected frame,t".into()))?;
        let f: u64 = f
            .trim()
            .parse()
            .map_err(|_| err(format!("frame {f:?} is not a frame number")))?;
        let t: f64 = t
            .trim()
            .parse()
            .ok()
            .filter(|t: &f64| t.is_finite())
            .ok_or_else(|| err(format!("t {t:?} is not a finite number")))?;
        if out.insert(f, t).is_some() {
            return Err(err(format!("frame {f} is listed twice")));
        }
    }
    Ok(out)
}

/// The width and height an image's header declares.
fn dimensions(bytes: &[u8]) -> Result<(u32, u32), String> {
    image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| e.to_string())?
        .into_dimensions()
        .map_err(|e| e.to_string())
}

fn image_error(entry: &str, detail: String) -> ClipError {
    ClipError::Image {
        entry: entry.to_string(),
        detail,
    }
}

/// Reads a clip archive held in memory, within `limits` (see [`open_clip`]).
///
/// # Errors
/// See [`ClipError`]: every refusal names the entry it is about.
pub fn clip_from_archive(bytes: &[u8], limits: ClipLimits) -> Result<Clip, ClipError> {
    open_clip(Arc::new(bytes.to_vec()), limits)
}

/// Reads a clip archive from `bytes` (a file, read where it lies), within `limits`. The
/// archive is read through once: names, sizes and the compression ratio checked, the small
/// files parsed, and each image's header checked against the rig. Pixels are read and decoded
/// later, frame by frame, through [`Clip::images`]; memory does not grow with the clip. A
/// tar.gz is decompressed into an unnamed temporary file (in the system's temporary folder)
/// while it is read, and its images are read back from there.
///
/// # Errors
/// See [`ClipError`]: every refusal names the entry it is about.
pub fn open_clip(bytes: Arc<dyn ArchiveBytes>, limits: ClipLimits) -> Result<Clip, ClipError> {
    let Scanned {
        mut small,
        images,
        store,
    } = scan(bytes, limits)?;
    let rig = Rig::from_json(&small.remove("rig.json").ok_or(ClipError::MissingRig)?)?;
    if u64::from(rig.width) * u64::from(rig.height) > limits.max_frame_pixels {
        return Err(ClipError::FrameTooLarge {
            width: rig.width,
            height: rig.height,
            limit: limits.max_frame_pixels,
        });
    }
    let truth = small
        .remove("truth.json")
        .map(|t| Truth::from_json(&t))
        .transpose()?;
    let truth_tracks = small
        .remove("truth_tracks.csv")
        .map(
            |t| match crate::tracks::parse_tracks(&t, crate::tracks::ParseLimits::default()) {
                Ok(crate::TrackInput::Labeled(tracks)) => Ok(tracks),
                Ok(crate::TrackInput::Unlabeled(_)) => Err(ClipError::TruthTracks(
                    "the rows carry no drone ids".to_string(),
                )),
                Err(e) => Err(ClipError::TruthTracks(e.to_string())),
            },
        )
        .transpose()?;
    let times = small
        .remove("frames.csv")
        .map(|c| frame_times(&c))
        .transpose()?;
    let mut sides: [BTreeMap<u64, (String, Found)>; 2] = [BTreeMap::new(), BTreeMap::new()];
    for (name, found) in images {
        if let Some((side, index)) = frame_of(&name)? {
            let s = usize::from(side == "right");
            if sides[s].insert(index, (name.clone(), found)).is_some() {
                return Err(ClipError::FrameName { entry: name });
            }
        }
    }
    let [mut left, mut right] = sides;
    for (from, to, missing) in [(&left, &right, "right"), (&right, &left, "left")] {
        if let Some((index, (entry, _))) = from.iter().find(|(i, _)| !to.contains_key(i)) {
            return Err(ClipError::Unpaired {
                entry: entry.clone(),
                index: *index,
                missing,
            });
        }
    }
    if left.is_empty() {
        return Err(ClipError::NoFrames);
    }
    let mut frames = Vec::with_capacity(left.len());
    while let (Some((index, (left_entry, l))), Some((_, (right_entry, r)))) =
        (left.pop_first(), right.pop_first())
    {
        for (entry, found) in [(&left_entry, &l), (&right_entry, &r)] {
            let (width, height) = found
                .size
                .clone()
                .map_err(|detail| image_error(entry, detail))?;
            if (width, height) != (rig.width, rig.height) {
                return Err(ClipError::ImageSize {
                    entry: entry.clone(),
                    width,
                    height,
                    rig_width: rig.width,
                    rig_height: rig.height,
                });
            }
        }
        let t = match &times {
            Some(times) => *times.get(&index).ok_or_else(|| ClipError::FramesCsv {
                line: 0,
                detail: format!("frame {index} ({left_entry}) is not listed"),
            })?,
            None => index as f64 / rig.fps,
        };
        frames.push(ClipFrame {
            index,
            t,
            left_entry,
            left: l.place,
            right_entry,
            right: r.place,
        });
    }
    Ok(Clip {
        rig,
        frames,
        truth,
        truth_tracks,
        store,
        entry_cap: limits.max_entry_bytes,
    })
}

impl Clip {
    /// A reader of the clip's images, for one thread (make one per thread: each reads on its
    /// own, without waiting for the others).
    pub fn images(&self) -> Images {
        Images {
            store: self.store.clone(),
            cap: self.entry_cap,
            buf: Vec::new(),
        }
    }
}

/// Reads and decodes a clip's images, one at a time, from where they lie in the archive.
pub struct Images {
    store: Store,
    cap: u64,
    buf: Vec<u8>,
}

impl Images {
    /// One side's encoded image (`right` false: the left one), as stored.
    ///
    /// # Errors
    /// [`ClipError::Damaged`] naming the entry, when the archive cannot be read where the image
    /// lay when the clip was opened (a file changed or cut short since).
    pub fn bytes(&mut self, frame: &ClipFrame, right: bool) -> Result<&[u8], ClipError> {
        let (entry, place) = frame.side(right);
        let damaged = |detail: String| ClipError::Damaged(format!("entry {entry:?}: {detail}"));
        match (&mut self.store, place) {
            (Store::Zip(zip), Place::Zip(i)) => {
                let mut file = zip.by_index(i).map_err(|e| damaged(e.to_string()))?;
                read_capped(entry, &mut file, self.cap, &mut self.buf)?;
            }
            (Store::Tar(bytes), Place::Tar { offset, len }) => {
                let len = usize::try_from(len.min(self.cap)).map_err(|e| damaged(e.to_string()))?;
                self.buf.resize(len, 0);
                let n = bytes
                    .read_full_at(offset, &mut self.buf)
                    .map_err(|e| damaged(e.to_string()))?;
                if n < len {
                    return Err(damaged("the archive ends inside it".to_string()));
                }
            }
            _ => return Err(damaged("not in this clip's archive".to_string())),
        }
        Ok(&self.buf)
    }

    /// One side decoded to 8-bit gray (`right` false: the left image).
    ///
    /// # Errors
    /// [`ClipError::Image`] naming the entry, for a truncated or corrupt image;
    /// [`ClipError::Damaged`] when it cannot be read (see [`Images::bytes`]).
    pub fn decode_gray(
        &mut self,
        frame: &ClipFrame,
        right: bool,
    ) -> Result<image::GrayImage, ClipError> {
        let entry = frame.side(right).0;
        let data = self.bytes(frame, right)?;
        decode_gray(entry, data)
    }
}

impl ClipFrame {
    /// One side's entry name and place.
    fn side(&self, right: bool) -> (&str, Place) {
        if right {
            (&self.right_entry, self.right)
        } else {
            (&self.left_entry, self.left)
        }
    }

    /// One side's entry name (`right` false: the left image's).
    pub fn entry(&self, right: bool) -> &str {
        self.side(right).0
    }
}

/// An encoded image (PNG or JPEG) decoded to 8-bit gray; errors name `entry`.
///
/// # Errors
/// [`ClipError::Image`] naming the entry, for a truncated or corrupt image.
pub fn decode_gray(entry: &str, data: &[u8]) -> Result<image::GrayImage, ClipError> {
    if data.starts_with(&[0xFF, 0xD8]) {
        return jpeg_luma(data).map_err(|e| image_error(entry, e));
    }
    image::load_from_memory(data)
        .map(|i| i.into_luma8())
        .map_err(|e| image_error(entry, e.to_string()))
}

/// A JPEG's luma plane alone: a colour image's chroma is never decoded, upsampled or
/// converted (the front end uses only brightness). A gray JPEG decodes as it is.
fn jpeg_luma(data: &[u8]) -> Result<image::GrayImage, String> {
    use zune_jpeg::zune_core::{
        bytestream::ZCursor, colorspace::ColorSpace, options::DecoderOptions,
    };
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::Luma);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), options);
    let pixels = decoder.decode().map_err(|e| format!("{e:?}"))?;
    let (w, h) = decoder
        .dimensions()
        .ok_or("no image size in the JPEG header")?;
    let size =
        |v: usize| u32::try_from(v).map_err(|_| format!("a JPEG {w}×{h} pixels is too large"));
    image::GrayImage::from_raw(size(w)?, size(h)?, pixels)
        .ok_or_else(|| format!("a JPEG {w}×{h} decoded to the wrong number of pixels"))
}

#[cfg(test)]
mod tests {
    use std::io::Write as _;

    use super::*;

    const RIG: &str = r#"{"fps": 10.0, "width": 32, "height": 24, "focal_px": 30.0,
        "cx": 15.5, "cy": 11.5, "baseline_m": 0.5}"#;

    fn png(width: u32, height: u32, shade: u8) -> Vec<u8> {
        let img = image::GrayImage::from_pixel(width, height, image::Luma([shade]));
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        out
    }

    fn good_files(frames: u64) -> Vec<(String, Vec<u8>)> {
        let mut files = vec![("rig.json".to_string(), RIG.as_bytes().to_vec())];
        for k in 0..frames {
            files.push((format!("left/{k:06}.png"), png(32, 24, 10 + k as u8)));
            files.push((format!("right/{k:06}.png"), png(32, 24, 20 + k as u8)));
        }
        files
    }

    fn zip_of(files: &[(String, Vec<u8>)]) -> Vec<u8> {
        let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated);
        for (name, data) in files {
            w.start_file(name.as_str(), opts).unwrap();
            w.write_all(data).unwrap();
        }
        w.finish().unwrap().into_inner()
    }

    fn tar_of(files: &[(String, Vec<u8>)], gzip: bool) -> Vec<u8> {
        let mut b = tar::Builder::new(Vec::new());
        for (name, data) in files {
            let mut h = tar::Header::new_gnu();
            h.set_size(data.len() as u64);
            h.set_mode(0o644);
            // Written raw, so that names a careful builder would refuse can be tested.
            let field = &mut h.as_old_mut().name;
            field[..name.len()].copy_from_slice(name.as_bytes());
            h.set_cksum();
            b.append(&h, data.as_slice()).unwrap();
        }
        let tar = b.into_inner().unwrap();
        if !gzip {
            return tar;
        }
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        gz.write_all(&tar).unwrap();
        gz.finish().unwrap()
    }

    #[test]
    fn zip_tar_and_tar_gz_read_the_same_clip() {
        let files = good_files(3);
        let from_zip = clip_from_archive(&zip_of(&files), ClipLimits::default()).unwrap();
        assert_eq!(from_zip.frames.len(), 3);
        assert_eq!(from_zip.rig.width, 32);
        assert!((from_zip.frames[2].t - 0.2).abs() < 1e-12, "index / fps");
        assert_eq!(from_zip.frames[1].left_entry, "left/000001.png");
        let mut images = from_zip.images();
        assert_eq!(
            images
                .decode_gray(&from_zip.frames[1], false)
                .unwrap()
                .get_pixel(3, 3)
                .0,
            [11]
        );
        assert_eq!(
            images
                .decode_gray(&from_zip.frames[1], true)
                .unwrap()
                .get_pixel(3, 3)
                .0,
            [21]
        );
        for gzip in [false, true] {
            let from_tar = clip_from_archive(&tar_of(&files, gzip), ClipLimits::default()).unwrap();
            assert_eq!(from_tar.rig, from_zip.rig, "gzip {gzip}");
            assert_eq!(pixels(&from_tar), pixels(&from_zip), "gzip {gzip}");
        }
    }

    /// A frame's number, time, left entry and decoded pixels, left and right.
    type Decoded = (u64, f64, String, Vec<u8>, Vec<u8>);

    /// Every frame, decoded.
    fn pixels(clip: &Clip) -> Vec<Decoded> {
        let mut images = clip.images();
        clip.frames
            .iter()
            .map(|f| {
                let l = images.decode_gray(f, false).unwrap().into_raw();
                let r = images.decode_gray(f, true).unwrap().into_raw();
                (f.index, f.t, f.left_entry.clone(), l, r)
            })
            .collect()
    }

    #[test]
    fn a_clip_reads_the_same_from_a_file_as_from_memory() {
        let mut files = good_files(4);
        // Entries out of frame order, right before left, as a tar of a folder may list them.
        files[1..].reverse();
        let dir = tempfile::tempdir().unwrap();
        for (name, archive) in [
            ("clip.zip", zip_of(&files)),
            ("clip.tar", tar_of(&files, false)),
            ("clip.tar.gz", tar_of(&files, true)),
        ] {
            let path = dir.path().join(name);
            std::fs::write(&path, &archive).unwrap();
            let from_file = open_clip(
                Arc::new(std::fs::File::open(&path).unwrap()),
                ClipLimits::default(),
            )
            .unwrap();
            let in_memory = clip_from_archive(&archive, ClipLimits::default()).unwrap();
            assert_eq!(from_file.frames.len(), 4, "{name}");
            assert_eq!(pixels(&from_file), pixels(&in_memory), "{name}");
            assert_eq!(
                from_file
                    .images()
                    .decode_gray(&from_file.frames[3], true)
                    .unwrap()
                    .get_pixel(0, 0)
                    .0,
                [23],
                "{name}: frame 3's right image"
            );
            // Two readers on two threads read the same images, each at its own pace.
            let (a, b) = std::thread::scope(|s| {
                let a = s.spawn(|| pixels(&from_file));
                let b = s.spawn(|| pixels(&from_file));
                (a.join().unwrap(), b.join().unwrap())
            });
            assert_eq!(a, b);
        }
    }

    #[test]
    fn a_file_cut_short_after_it_was_opened_is_refused_by_entry() {
        let dir = tempfile::tempdir().unwrap();
        for (name, archive) in [
            ("clip.zip", zip_of(&good_files(3))),
            ("clip.tar", tar_of(&good_files(3), false)),
        ] {
            let path = dir.path().join(name);
            std::fs::write(&path, &archive).unwrap();
            let clip = open_clip(
                Arc::new(std::fs::File::open(&path).unwrap()),
                ClipLimits::default(),
            )
            .unwrap();
            std::fs::OpenOptions::new()
                .write(true)
                .open(&path)
                .unwrap()
                .set_len(100)
                .unwrap();
            let e = clip
                .images()
                .decode_gray(&clip.frames[2], false)
                .unwrap_err();
            assert!(
                matches!(&e, ClipError::Damaged(d) if d.contains("left/000002.png")),
                "{name}: {e}"
            );
        }
    }

    #[test]
    fn frames_csv_sets_the_times_and_truth_is_read() {
        let mut files = good_files(2);
        files.push(("frames.csv".into(), b"frame,t\n0,5.0\n1,5.25\n".to_vec()));
        files.push((
            "truth.json".into(),
            br#"{"topology": "ring", "edges": [["1", "2"]], "turns": []}"#.to_vec(),
        ));
        files.push(("./notes.txt".into(), b"ignored".to_vec()));
        let clip = clip_from_archive(&zip_of(&files), ClipLimits::default()).unwrap();
        assert_eq!(
            clip.frames.iter().map(|f| f.t).collect::<Vec<_>>(),
            vec![5.0, 5.25]
        );
        assert!(clip.truth.is_some());
    }

    fn refused(bytes: &[u8], limits: ClipLimits) -> ClipError {
        clip_from_archive(bytes, limits).unwrap_err()
    }

    #[test]
    fn every_attack_and_mistake_is_refused_by_name() {
        let d = ClipLimits::default();
        let with = |extra: (&str, Vec<u8>)| {
            let mut f = good_files(1);
            f.push((extra.0.to_string(), extra.1));
            f
        };
        // Paths leaving the root, in zip and tar.
        for evil in [
            "../evil.png",
            "left/../../evil",
            "/etc/passwd",
            "left\\000002.png",
            "C:/x",
        ] {
            let e = refused(&zip_of(&with((evil, vec![1]))), d);
            assert!(
                matches!(&e, ClipError::PathEscape { entry } if entry == evil),
                "{evil}: {e}"
            );
            let e = refused(&tar_of(&with((evil, vec![1])), false), d);
            assert!(matches!(e, ClipError::PathEscape { .. }), "tar {evil}: {e}");
        }
        // Links.
        let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let opts = zip::write::SimpleFileOptions::default();
        w.start_file("rig.json", opts).unwrap();
        w.write_all(RIG.as_bytes()).unwrap();
        w.add_symlink("left/000000.png", "/etc/shadow", opts)
            .unwrap();
        let link = w.finish().unwrap().into_inner();
        assert!(
            matches!(refused(&link, d), ClipError::Link { entry } if entry == "left/000000.png")
        );
        let mut b = tar::Builder::new(Vec::new());
        let mut h = tar::Header::new_gnu();
        h.set_entry_type(tar::EntryType::Symlink);
        h.set_size(0);
        b.append_link(&mut h, "right/000000.png", "/etc/shadow")
            .unwrap();
        let tar_link = b.into_inner().unwrap();
        assert!(matches!(refused(&tar_link, d), ClipError::Link { .. }));
        // A bomb: 8 MiB of zeros compress to a few kB.
        let bomb = with(("left/000009.png", vec![0u8; 8 << 20]));
        assert!(
            matches!(refused(&zip_of(&bomb), d), ClipError::Ratio { entry, .. } if entry == "left/000009.png")
        );
        assert!(matches!(
            refused(&tar_of(&bomb, true), d),
            ClipError::Ratio { .. }
        ));
        // Caps on entries and sizes, counted from the bytes read.
        let small = ClipLimits {
            max_entries: 2,
            ..d
        };
        assert!(matches!(
            refused(&zip_of(&good_files(1)), small),
            ClipError::TooManyEntries { limit: 2 }
        ));
        let tiny = ClipLimits {
            max_entry_bytes: 100,
            ..d
        };
        assert!(matches!(
            refused(&zip_of(&good_files(1)), tiny),
            ClipError::EntryTooLarge { .. }
        ));
        let total = ClipLimits {
            max_total_bytes: 300,
            ..d
        };
        assert!(matches!(
            refused(&tar_of(&good_files(3), false), total),
            ClipError::TooLarge { limit: 300 }
        ));
        // Content mistakes.
        let no_rig: Vec<_> = good_files(1).into_iter().skip(1).collect();
        assert_eq!(refused(&zip_of(&no_rig), d), ClipError::MissingRig);
        let small = ClipLimits {
            max_frame_pixels: 32 * 24 - 1,
            ..d
        };
        assert_eq!(
            refused(&zip_of(&good_files(2)), small),
            ClipError::FrameTooLarge {
                width: 32,
                height: 24,
                limit: 767
            }
        );
        let mut unequal = good_files(2);
        unequal.retain(|(n, _)| n != "right/000001.png");
        let e = refused(&zip_of(&unequal), d);
        assert!(
            matches!(&e, ClipError::Unpaired { entry, index: 1, missing: "right" } if entry == "left/000001.png"),
            "{e}"
        );
        let mut resized = good_files(1);
        resized[2].1 = png(16, 24, 0);
        let e = refused(&zip_of(&resized), d);
        assert!(matches!(e, ClipError::ImageSize { width: 16, .. }), "{e}");
        let e = refused(&zip_of(&with(("left/frame.png", vec![1]))), d);
        assert!(matches!(e, ClipError::FrameName { .. }), "{e}");
        let e = refused(
            &zip_of(&with(("frames.csv", b"frame,t\n0,soon\n".to_vec()))),
            d,
        );
        assert!(matches!(e, ClipError::FramesCsv { line: 2, .. }), "{e}");
        let rig_only = vec![("rig.json".to_string(), RIG.as_bytes().to_vec())];
        assert_eq!(refused(&zip_of(&rig_only), d), ClipError::NoFrames);
        assert_eq!(refused(b"hello", d), ClipError::NotAnArchive);
        assert!(matches!(
            refused(b"PK\x03\x04garbage", d),
            ClipError::Damaged(_)
        ));
        let bad_rig = with(("rig.json", b"{}".to_vec()));
        assert!(matches!(
            refused(&zip_of(&bad_rig[1..]), d),
            ClipError::Rig(_)
        ));
        // A truncated image: the header reads, the pixels do not.
        let mut cut = good_files(1);
        let whole = cut[1].1.clone();
        cut[1].1 = whole[..whole.len() - 20].to_vec();
        let clip = clip_from_archive(&zip_of(&cut), d).unwrap();
        let e = clip
            .images()
            .decode_gray(&clip.frames[0], false)
            .unwrap_err();
        assert!(
            matches!(&e, ClipError::Image { entry, .. } if entry == "left/000000.png"),
            "{e}"
        );
    }
}
