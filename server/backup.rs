//! `swarmtopo backup DEST`: a consistent copy of a data dir (the database as of one moment, and
//! the recordings it names), usable itself as a data dir, made while the server runs.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use clap::Args;

use crate::store::Store;

/// Settings of `swarmtopo backup`.
#[derive(Debug, Clone, Args)]
pub struct BackupArgs {
    /// Where to write the copy: a folder that does not exist yet, or an empty one.
    pub dest: PathBuf,
    /// The data dir to copy (the server's `--data-dir`).
    #[arg(long, env = "SWARMTOPO_DATA_DIR", default_value = "swarmtopo-data")]
    pub data_dir: PathBuf,
}

/// What a backup copied.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BackupSummary {
    /// Jobs in the copied database.
    pub jobs: i64,
    /// Recordings copied.
    pub recordings: usize,
    /// Their bytes.
    pub bytes: u64,
}

fn io<T>(r: std::io::Result<T>, path: &Path) -> anyhow::Result<T> {
    r.with_context(|| path.display().to_string())
}

/// Copies the data dir `src` into `dest`: first the database with `VACUUM INTO` (one
/// transaction's view, while the server goes on writing), then every recording that copy names.
/// Recordings are immutable files named by their hash, so copying them after the snapshot is
/// consistent with it.
///
/// # Errors
/// `dest` exists and is not empty, `src` holds no database, a recording is missing (deleted
/// while the backup ran: run it again), or a disk error.
pub async fn backup(src: &Path, dest: &Path) -> anyhow::Result<BackupSummary> {
    if dest.exists() {
        let mut entries = io(std::fs::read_dir(dest), dest)?;
        if entries.next().is_some() {
            bail!(
                "{}: exists and is not empty; give a new folder",
                dest.display()
            );
        }
    }
    let store = Store::open_existing(src)
        .await
        .with_context(|| format!("opening the data dir {}", src.display()))?;
    for sub in ["recordings", "tmp"] {
        let path = dest.join(sub);
        io(std::fs::create_dir_all(&path), &path)?;
    }
    let db = dest.join("swarmtopo.db");
    store
        .copy_database_to(&db)
        .await
        .with_context(|| format!("copying the database to {}", db.display()))?;
    store.close().await;
    let copy = Store::open_existing(dest).await?;
    let hashes = copy.recording_hashes().await?;
    let jobs = copy.job_count().await?;
    copy.close().await;
    let mut bytes = 0;
    for sha in &hashes {
        let from = src.join("recordings").join(sha);
        let to = dest.join("recordings").join(sha);
        if !from.is_file() {
            bail!(
                "recording {sha} was deleted while the backup ran; run the backup again into a new folder"
            );
        }
        bytes += io(std::fs::copy(&from, &to), &from)?;
        io(std::fs::File::open(&to).and_then(|f| f.sync_all()), &to)?;
    }
    let recordings = dest.join("recordings");
    io(
        std::fs::File::open(&recordings).and_then(|d| d.sync_all()),
        &recordings,
    )?;
    Ok(BackupSummary {
        jobs,
        recordings: hashes.len(),
        bytes,
    })
}

/// Runs `swarmtopo backup`.
///
/// # Errors
/// See [`backup`].
pub fn run(args: &BackupArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let summary = runtime.block_on(backup(&args.data_dir, &args.dest))?;
    println!(
        "backed up {} jobs and {} recordings ({} bytes) from {} to {}",
        summary.jobs,
        summary.recordings,
        summary.bytes,
        args.data_dir.display(),
        args.dest.display()
    );
    Ok(())
}
