//! Uploads: a body streamed to a temporary file in the data dir with a running SHA-256 and a
//! size cap, checked, then moved to `recordings/<sha256>` and recorded. Nothing is stored
//! unless the whole body arrived and passed the checks.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use axum::body::Bytes;
use futures_util::{Stream, StreamExt as _};
use sha2::{Digest as _, Sha256};
use swarmtopo_pipeline::tracks::{ParseLimits, parse_tracks};

use crate::analyze::is_archive;
use crate::error::ApiError;
use crate::model::Recording;
use crate::store::{NewRecording, Store, hex, new_id};
use swarmtopo_pipeline::clip::{ArchiveBytes, ClipError, ClipLimits, open_clip};

/// An upload on disk, removed when dropped unless it was moved into the store.
#[derive(Debug)]
pub struct TempUpload {
    path: PathBuf,
    /// SHA-256 of the content, hex.
    pub sha256: String,
    /// Size in bytes.
    pub bytes: u64,
}

impl Drop for TempUpload {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// What a recording's bytes are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// CSV track file.
    Csv,
    /// NDJSON track file.
    Ndjson,
    /// Stereo clip archives.
    Zip,
    /// A tar archive.
    Tar,
    /// A gzip-compressed tar archive.
    Gzip,
}

impl Format {
    /// The format a media type names; `None` for a type that names none (octet-stream, or no
    /// Content-Type at all: the bytes then decide).
    ///
    /// # Errors
    /// A media type that is none of the accepted ones.
    pub fn from_media_type(media: &str) -> Result<Option<Format>, ApiError> {
        let essence = media
            .split(';')
            .next()
            .unwrap_or("")
            .trim()
            .to_ascii_lowercase();
        Ok(Some(match essence.as_str() {
            "text/csv" => Format::Csv,
            "application/x-ndjson" | "application/ndjson" | "application/jsonl" => Format::Ndjson,
            "application/zip" => Format::Zip,
            "application/x-tar" => Format::Tar,
            "application/gzip" | "application/x-gzip" => Format::Gzip,
            "" | "application/octet-stream" => return Ok(None),
            other => {
                return Err(ApiError::UnsupportedMedia(format!(
                    "Content-Type {other} is not a recording; send text/csv or application/x-ndjson \
                     (tracks), or application/zip, application/x-tar or application/gzip (stereo clips)"
                )));
            }
        }))
    }

    /// The format the bytes look like.
    pub fn sniff(head: &[u8]) -> Format {
        if head.starts_with(b"PK\x03\x04") {
            Format::Zip
        } else if head.starts_with(b"\x1f\x8b") {
            Format::Gzip
        } else if head.get(257..262) == Some(b"ustar") {
            Format::Tar
        } else if head.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{') {
            Format::Ndjson
        } else {
            Format::Csv
        }
    }

    /// The stored name.
    pub fn as_str(self) -> &'static str {
        match self {
            Format::Csv => "csv",
            Format::Ndjson => "ndjson",
            Format::Zip => "zip",
            Format::Tar => "tar",
            Format::Gzip => "gzip",
        }
    }

    /// `tracks` or `stereo`.
    pub fn kind(self) -> &'static str {
        match self {
            Format::Csv | Format::Ndjson => "tracks",
            Format::Zip | Format::Tar | Format::Gzip => "stereo",
        }
    }
}

/// Streams `body` into a temporary file under `tmp`, hashing as it goes; refuses past `limit`
/// bytes (the partial file is removed).
///
/// # Errors
/// [`ApiError::TooLarge`] past the limit, [`ApiError::BadRequest`] when the body breaks off
/// ([`ApiError::RequestTimeout`] when it goes silent), [`ApiError::InsufficientStorage`] when the
/// disk is full, [`ApiError::Internal`] when it fails otherwise.
pub async fn save_stream<S, E>(mut body: S, tmp: &Path, limit: u64) -> Result<TempUpload, ApiError>
where
    S: Stream<Item = Result<Bytes, E>> + Unpin,
    E: std::error::Error + 'static,
{
    let path = tmp.join(new_id("upload"));
    let file = std::fs::File::create(&path).map_err(|e| ApiError::io(&path, &e))?;
    let mut upload = TempUpload {
        path,
        sha256: String::new(),
        bytes: 0,
    };
    let mut out = std::io::BufWriter::with_capacity(1 << 20, file);
    let mut hasher = Sha256::new();
    while let Some(chunk) = body.next().await {
        let chunk = chunk.map_err(|e| ApiError::body_broke(&e))?;
        upload.bytes += chunk.len() as u64;
        if upload.bytes > limit {
            drain(&mut body, upload.bytes).await;
            return Err(ApiError::TooLarge(limit));
        }
        hasher.update(&chunk);
        out.write_all(&chunk)
            .map_err(|e| ApiError::io(&upload.path, &e))?;
    }
    let file = out
        .into_inner()
        .map_err(|e| ApiError::io(&upload.path, e.error()))?;
    file.sync_all()
        .map_err(|e| ApiError::io(&upload.path, &e))?;
    upload.sha256 = hex(&hasher.finalize());
    Ok(upload)
}

/// Whether the file at `path` holds `bytes` bytes whose SHA-256 is `sha256` (hex).
pub fn file_holds(path: &Path, sha256: &str, bytes: u64) -> bool {
    if std::fs::metadata(path).map_or(true, |m| m.len() != bytes) {
        return false;
    }
    file_sha256(path).is_ok_and(|h| h == sha256)
}

/// The SHA-256 (hex) of the file at `path`, read in blocks.
///
/// # Errors
/// The file cannot be opened or read.
pub fn file_sha256(path: &Path) -> std::io::Result<String> {
    let mut file = std::fs::File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        match std::io::Read::read(&mut file, &mut buf) {
            Ok(0) => break,
            Ok(n) => hasher.update(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(hex(&hasher.finalize()))
}

/// How much of a body past the limit is still read (and dropped) before the 413 goes out, so a
/// client that overshoots a little gets the answer instead of a connection reset.
const DRAIN_BYTES: u64 = 4 << 20;

/// How long that may take.
const DRAIN_FOR: std::time::Duration = std::time::Duration::from_secs(2);

/// Reads and drops up to [`DRAIN_BYTES`] of a body that is refused, so that the client, still
/// sending, reads the refusal instead of a connection reset.
pub async fn drain_body(body: axum::body::Body) {
    drain(&mut body.into_data_stream(), 0).await;
}

async fn drain<S, E>(body: &mut S, mut read: u64)
where
    S: Stream<Item = Result<Bytes, E>> + Unpin,
{
    let stop_at = read + DRAIN_BYTES;
    let _ = tokio::time::timeout(DRAIN_FOR, async {
        while let Some(Ok(chunk)) = body.next().await {
            read += chunk.len() as u64;
            if read > stop_at {
                return;
            }
        }
    })
    .await;
}

/// Checks a stereo clip as far as can be done quickly: the archive, its names, sizes and
/// ratio, rig.json, frames.csv, truth files, image sizes, and the first pair decodes.
///
/// # Errors
/// What is wrong, naming the entry.
pub fn check_clip(archive: Arc<dyn ArchiveBytes>, max_frame_pixels: u64) -> Result<(), ClipError> {
    let limits = ClipLimits {
        max_frame_pixels,
        ..ClipLimits::default()
    };
    let clip = open_clip(archive, limits)?;
    if let Some(first) = clip.frames.first() {
        let mut images = clip.images();
        images.decode_gray(first, false)?;
        images.decode_gray(first, true)?;
    }
    Ok(())
}

/// Checks an upload and stores it as a recording: `true` when it is new. Track files must parse
/// (the error names the line and field); stereo clips must pass [`check_clip`] (the error
/// names the entry).
///
/// # Errors
/// [`ApiError::Invalid`] for an empty or malformed track file or clip, [`ApiError::Internal`]
/// when the disk or database fails.
pub async fn store_upload(
    store: &Store,
    upload: TempUpload,
    declared: Option<Format>,
    max_frame_pixels: u64,
) -> Result<(Recording, bool), ApiError> {
    if upload.bytes == 0 {
        return Err(ApiError::Invalid("the recording is empty".to_string()));
    }
    let path = upload.path.clone();
    let checked = tokio::task::spawn_blocking(move || -> Result<Format, ApiError> {
        let unreadable = |e: std::io::Error| ApiError::Internal(format!("{}: {e}", path.display()));
        let file = std::fs::File::open(&path).map_err(unreadable)?;
        let mut head = [0u8; 512];
        let n = file.read_full_at(0, &mut head).map_err(unreadable)?;
        let sniffed = Format::sniff(&head[..n]);
        let format = match declared {
            Some(f) if f.kind() == "tracks" && is_archive(&head[..n]) => {
                return Err(ApiError::Invalid(format!(
                    "the body is a {} archive, not the {} track file its Content-Type says",
                    sniffed.as_str(),
                    f.as_str()
                )));
            }
            Some(f) => f,
            None => sniffed,
        };
        if format.kind() == "stereo" {
            // Read where it lies, never whole: a long clip is checked in bounded memory.
            check_clip(Arc::new(file), max_frame_pixels)
                .map_err(|e| ApiError::Invalid(format!("stereo clip: {e}")))?;
            return Ok(format);
        }
        let bytes = crate::mapped::read(&path).map_err(unreadable)?;
        parse_tracks(&bytes, ParseLimits::default())
            .map_err(|e| ApiError::Invalid(format!("track file: {e}")))?;
        Ok(format)
    })
    .await
    .map_err(|e| ApiError::Internal(format!("checking an upload: {e}")))??;
    keep_upload(store, upload, checked).await
}

/// Stores an upload already known to be a valid recording of `format` (written by the server
/// itself from checked points): moved into `recordings/`, then recorded; `true` when new.
///
/// # Errors
/// [`ApiError::Internal`] when the disk or database fails.
pub async fn keep_upload(
    store: &Store,
    upload: TempUpload,
    checked: Format,
) -> Result<(Recording, bool), ApiError> {
    let target = store.recording_path(&upload.sha256);
    // The same bytes stored before are kept only when they are still whole: a file that went
    // missing, was cut short or changed on disk is replaced by the upload.
    let intact = {
        let (target, sha256, bytes) = (target.clone(), upload.sha256.clone(), upload.bytes);
        tokio::task::spawn_blocking(move || file_holds(&target, &sha256, bytes))
            .await
            .map_err(|e| ApiError::Internal(format!("checking a stored recording: {e}")))?
    };
    if !intact {
        if target.exists() {
            tracing::warn!(path = %target.display(), "a stored recording was damaged: replaced by the upload");
        }
        std::fs::rename(&upload.path, &target).map_err(|e| ApiError::io(&target, &e))?;
        if let Some(dir) = target.parent() {
            std::fs::File::open(dir)
                .and_then(|d| d.sync_all())
                .map_err(|e| ApiError::Internal(format!("{}: {e}", dir.display())))?;
        }
    }
    let stored = store
        .insert_recording(&NewRecording {
            sha256: upload.sha256.clone(),
            kind: checked.kind(),
            format: checked.as_str(),
            bytes: upload.bytes as i64,
        })
        .await?;
    Ok(stored)
}
