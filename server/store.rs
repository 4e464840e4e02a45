//! The store: every SQL statement of the server, on one SQLite file in the data dir (WAL mode,
//! `synchronous = FULL` so that whatever a client was told is stored survives a power cut).
//!
//! The jobs table is also the queue: [`Store::claim`] takes the oldest queued job under a lease,
//! [`Store::heartbeat`] renews it, [`Store::rescue`] puts back jobs whose lease ran out, and
//! [`Store::finish`] writes a job's results and final state in one transaction that checks the
//! lease, so a job run twice never has its results twice.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::str::FromStr as _;
use std::sync::Arc;
use std::time::Duration;

use serde_json::Value;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow,
    SqliteSynchronous,
};
use sqlx::{Row as _, Sqlite, Transaction};
use swarmtopo_pipeline::Report;

use crate::clock::{now_ms, rfc3339};
use crate::model::{Job, JobState, Page, Recording};

/// How long a connection waits for another writer before giving up.
const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// Why the store failed. All of these are the server's fault, not the client's.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite refused or failed a statement.
    #[error("database: {0}")]
    Sql(#[from] sqlx::Error),
    /// The schema could not be brought up to date.
    #[error("migrating the database: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// Another process (a server) holds the data dir's lock.
    #[error("{path} is held by another process: a swarmtopo server already runs on this data dir")]
    InUse {
        /// The lock file.
        path: PathBuf,
    },
    /// The data dir could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A stored value does not parse (the database was edited by hand, or is damaged).
    #[error("stored {what} of {id} is damaged: {detail}")]
    Damaged {
        /// Which value.
        what: &'static str,
        /// Whose.
        id: String,
        /// What is wrong.
        detail: String,
    },
}

impl StoreError {
    /// Whether the disk (or the database file's filesystem) is full.
    pub fn is_disk_full(&self) -> bool {
        match self {
            // SQLITE_FULL, and SQLITE_IOERR_WRITE as it reports ENOSPC on some systems.
            StoreError::Sql(sqlx::Error::Database(db)) => {
                matches!(db.code().as_deref(), Some("13")) || db.message().contains("disk is full")
            }
            StoreError::Sql(sqlx::Error::Io(e)) | StoreError::Io { source: e, .. } => {
                crate::error::is_disk_full(e)
            }
            _ => false,
        }
    }
}

/// The store's result.
pub type StoreResult<T> = Result<T, StoreError>;

/// The database and the recordings folder of one data dir.
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
    dir: PathBuf,
    changes: tokio::sync::broadcast::Sender<String>,
    /// The data dir's lock (`swarmtopo.lock`), held while any clone of a [`Store::open`]ed
    /// store lives: one server per data dir.
    _lock: Option<Arc<std::fs::File>>,
}

/// What [`Store::subscribe`] hears when every job may have changed (a rescue).
pub const ANY_JOB: &str = "*";

/// A recording about to be stored: its bytes are already at [`Store::recording_path`].
#[derive(Debug, Clone)]
pub struct NewRecording {
    /// SHA-256, hex.
    pub sha256: String,
    /// `tracks` or `stereo`.
    pub kind: &'static str,
    /// `csv`, `ndjson`, `zip`, `tar` or `gzip`.
    pub format: &'static str,
    /// Size in bytes.
    pub bytes: i64,
}

/// A job about to be queued.
#[derive(Debug, Clone)]
pub struct NewJob {
    /// The recording to analyse.
    pub recording_id: String,
    /// The parameters the client set, a JSON object.
    pub params: Value,
    /// truth.json, when given.
    pub truth: Option<String>,
    /// How many starts it gets before it fails for good.
    pub max_attempts: i64,
    /// The Idempotency-Key and the hash of the request it came with.
    pub idempotency: Option<(String, String)>,
    /// Most queued jobs allowed; this one is refused when that many are waiting.
    pub max_queued: i64,
}

/// What became of a submission.
#[derive(Debug, Clone)]
pub enum Submitted {
    /// A new job was queued.
    Created(Job),
    /// The Idempotency-Key was seen before with the same request: the first job.
    Replayed(Job),
    /// The Idempotency-Key was seen before with another request.
    KeyReused,
    /// The queue is full.
    QueueFull,
    /// No such recording.
    NoRecording,
}

/// What a delete found.
#[derive(Debug, Clone, PartialEq)]
pub enum Deleted {
    /// Gone.
    Done,
    /// No such thing.
    NotFound,
    /// Still in use: by a job that is not final (for a recording), or running (for a job).
    InUse(String),
}

/// Filters of a job listing.
#[derive(Debug, Clone, Default)]
pub struct JobFilter {
    /// Only jobs in this state.
    pub state: Option<JobState>,
    /// Only jobs whose verdict is this topology.
    pub topology: Option<String>,
    /// Only jobs created at or after this time, Unix ms.
    pub created_since_ms: Option<i64>,
    /// Only jobs created before this time, Unix ms.
    pub created_until_ms: Option<i64>,
    /// Only jobs of this recording.
    pub recording_id: Option<String>,
}

/// A job a worker claimed.
#[derive(Debug, Clone)]
pub struct Claimed {
    /// The job.
    pub id: String,
    /// The content hash of its recording (the file under `recordings/`).
    pub sha256: String,
    /// The recording's kind.
    pub kind: String,
    /// The parameters, a JSON object.
    pub params: Value,
    /// truth.json, when given.
    pub truth: Option<String>,
    /// This start's number, from 1.
    pub attempt: i64,
}

/// What a heartbeat learnt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Beat {
    /// The lease is renewed.
    Held,
    /// The lease is renewed and a client asked to cancel.
    CancelRequested,
    /// The lease is no longer ours (it ran out and the job was rescued).
    Lost,
}

/// How a worker leaves a job.
#[derive(Debug)]
pub enum Outcome<'a> {
    /// With its results.
    Succeeded {
        /// The report.
        report: &'a Report,
        /// Its JSON, as served.
        report_json: &'a str,
        /// The tracks used, CSV t,id,x,y,z.
        tracks_csv: &'a [u8],
    },
    /// With an error that another attempt would repeat.
    Failed(String),
    /// At a client's request.
    Cancelled,
    /// Back to the queue, this attempt not counted (the server is shutting down).
    Requeued,
}

/// Counts for `/v1/stats`.
#[derive(Debug, Clone, Default, serde::Serialize, utoipa::ToSchema)]
pub struct Stats {
    /// Jobs in each state (every state present).
    pub jobs_by_state: BTreeMap<String, i64>,
    /// Succeeded jobs by verdict.
    pub verdicts_by_topology: BTreeMap<String, i64>,
    /// Per time bucket, oldest first.
    pub over_time: Vec<StatsBucket>,
}

/// One bucket of `/v1/stats`.
#[derive(Debug, Clone, Default, serde::Serialize, utoipa::ToSchema)]
pub struct StatsBucket {
    /// Start of the bucket, RFC 3339 UTC.
    pub start: String,
    /// Jobs created in it.
    pub jobs: i64,
    /// Of those, by state.
    pub by_state: BTreeMap<String, i64>,
    /// Of those that succeeded, by verdict.
    pub by_topology: BTreeMap<String, i64>,
}

/// One turn event, as stored.
#[derive(Debug, Clone, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct StoredTurn {
    /// The drone.
    pub drone: String,
    /// When, seconds.
    pub t: f64,
    /// Where, metres.
    pub x: f64,
    /// Where, metres.
    pub y: f64,
    /// Where, metres.
    pub z: f64,
    /// Heading change, degrees.
    pub angle_deg: f64,
}

const JOB_COLUMNS: &str = "id, recording_id, state, stage, progress, attempts, error, params, \
     truth IS NOT NULL AS has_truth, created_at, started_at, finished_at, verdict, drones, \
     duration_s";

fn job_from_row(row: &SqliteRow) -> StoreResult<Job> {
    let id: String = row.try_get("id")?;
    let damaged = |what: &'static str, detail: String| StoreError::Damaged {
        what,
        id: id.clone(),
        detail,
    };
    let state: String = row.try_get("state")?;
    let state = JobState::parse(&state).ok_or_else(|| damaged("state", state.clone()))?;
    let params: String = row.try_get("params")?;
    let params = serde_json::from_str(&params).map_err(|e| damaged("params", e.to_string()))?;
    let verdict: Option<String> = row.try_get("verdict")?;
    let verdict = verdict
        .map(|v| serde_json::from_str(&v))
        .transpose()
        .map_err(|e| damaged("verdict", e.to_string()))?;
    Ok(Job {
        recording_id: row.try_get("recording_id")?,
        state,
        stage: row.try_get("stage")?,
        progress: row.try_get("progress")?,
        attempts: row.try_get("attempts")?,
        error: row.try_get("error")?,
        params,
        has_truth: row.try_get("has_truth")?,
        created_at: row.try_get("created_at")?,
        started_at: row.try_get("started_at")?,
        finished_at: row.try_get("finished_at")?,
        verdict,
        drones: row.try_get("drones")?,
        duration_s: row.try_get("duration_s")?,
        id,
    })
}

fn recording_from_row(row: &SqliteRow) -> StoreResult<Recording> {
    Ok(Recording {
        id: row.try_get("id")?,
        kind: row.try_get("kind")?,
        format: row.try_get("format")?,
        bytes: row.try_get("bytes")?,
        sha256: row.try_get("sha256")?,
        created_at: row.try_get("created_at")?,
    })
}

/// A fresh random id with a prefix: `prefix_` and 20 hex digits (80 bits).
pub fn new_id(prefix: &str) -> String {
    use rand::RngCore as _;
    let mut bytes = [0u8; 10];
    rand::rng().fill_bytes(&mut bytes);
    format!("{prefix}_{}", hex(&bytes))
}

/// Lower-case hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The id of the recording with this content hash.
pub fn recording_id(sha256: &str) -> String {
    format!("rec_{}", &sha256[..24.min(sha256.len())])
}

impl Store {
    /// Opens (creating on first use) the data dir: `swarmtopo.db`, `recordings/` and `tmp/`;
    /// takes its lock, so no second server runs on it; brings the schema up to date.
    ///
    /// # Errors
    /// The folder cannot be made, another process holds the data dir, the database cannot be
    /// opened, or a migration fails.
    pub async fn open(dir: &Path) -> StoreResult<Store> {
        for sub in ["", "recordings", "tmp"] {
            let path = dir.join(sub);
            std::fs::create_dir_all(&path).map_err(|source| StoreError::Io { path, source })?;
        }
        let path = dir.join("swarmtopo.lock");
        let lock = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|source| StoreError::Io {
                path: path.clone(),
                source,
            })?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => return Err(StoreError::InUse { path }),
            Err(std::fs::TryLockError::Error(source)) => {
                return Err(StoreError::Io { path, source });
            }
        }
        let options = SqliteConnectOptions::from_str("sqlite://")?
            .filename(dir.join("swarmtopo.db"))
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .busy_timeout(BUSY_TIMEOUT)
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(8)
            .connect_with(options)
            .await?;
        sqlx::migrate!("./migrations").run(&pool).await?;
        Ok(Store {
            pool,
            dir: dir.to_path_buf(),
            changes: tokio::sync::broadcast::channel(1024).0,
            _lock: Some(Arc::new(lock)),
        })
    }

    /// Opens the database of an existing data dir as it is: no folder is made and no migration
    /// runs (for `swarmtopo backup`, which may run beside a live server).
    ///
    /// # Errors
    /// There is no database there, or it cannot be opened.
    pub async fn open_existing(dir: &Path) -> StoreResult<Store> {
        let path = dir.join("swarmtopo.db");
        if !path.is_file() {
            return Err(StoreError::Io {
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no database here"),
                path,
            });
        }
        let options = SqliteConnectOptions::from_str("sqlite://")?
            .filename(path)
            .busy_timeout(BUSY_TIMEOUT)
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(2)
            .connect_with(options)
            .await?;
        Ok(Store {
            pool,
            dir: dir.to_path_buf(),
            changes: tokio::sync::broadcast::channel(1024).0,
            _lock: None,
        })
    }

    /// Writes a consistent copy of the database, as of one moment, to `dest` (SQLite's
    /// `VACUUM INTO`; safe while others read and write).
    ///
    /// # Errors
    /// `dest` exists or cannot be written.
    pub async fn copy_database_to(&self, dest: &Path) -> StoreResult<()> {
        sqlx::query("VACUUM INTO ?1")
            .bind(dest.to_string_lossy().into_owned())
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// The content hash of every stored recording.
    ///
    /// # Errors
    /// The database failed.
    pub async fn recording_hashes(&self) -> StoreResult<Vec<String>> {
        Ok(
            sqlx::query_scalar("SELECT sha256 FROM recordings ORDER BY sha256")
                .fetch_all(&self.pool)
                .await?,
        )
    }

    /// Number of jobs.
    ///
    /// # Errors
    /// The database failed.
    pub async fn job_count(&self) -> StoreResult<i64> {
        Ok(sqlx::query_scalar("SELECT count(*) FROM jobs")
            .fetch_one(&self.pool)
            .await?)
    }

    /// The ids of jobs as this process changes them (state, stage, progress), or [`ANY_JOB`].
    /// Changes made by other processes on the same database are not heard: poll for those.
    pub fn subscribe(&self) -> tokio::sync::broadcast::Receiver<String> {
        self.changes.subscribe()
    }

    fn changed(&self, id: &str) {
        let _ = self.changes.send(id.to_string());
    }

    /// The data dir.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Where the bytes of the recording with this hash live.
    pub fn recording_path(&self, sha256: &str) -> PathBuf {
        self.dir.join("recordings").join(sha256)
    }

    /// A folder for uploads in progress, on the same file system as the recordings.
    pub fn tmp_dir(&self) -> PathBuf {
        self.dir.join("tmp")
    }

    /// Closes the pool, waiting for connections to be returned.
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Whether the database answers.
    ///
    /// # Errors
    /// It does not.
    pub async fn ping(&self) -> StoreResult<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    /// Whether the store can take work: the database answers and its file is still in place,
    /// and the recordings' folder takes a write.
    ///
    /// # Errors
    /// What is wrong, named.
    pub async fn check_ready(&self) -> StoreResult<()> {
        self.ping().await?;
        let db = self.dir.join("swarmtopo.db");
        tokio::fs::metadata(&db)
            .await
            .map_err(|source| StoreError::Io {
                path: db.clone(),
                source,
            })?;
        // The probe goes where uploads go first: the folder that must take their bytes.
        let probe = self.tmp_dir().join(new_id("ready"));
        let wrote = tokio::fs::write(&probe, b"ready").await;
        let _ = tokio::fs::remove_file(&probe).await;
        wrote.map_err(|source| StoreError::Io {
            path: self.tmp_dir(),
            source,
        })
    }

    /// Stores a recording whose bytes are in place; `true` when it is new, `false` when the same
    /// content was stored before (the first one is returned).
    ///
    /// # Errors
    /// The database failed.
    pub async fn insert_recording(&self, new: &NewRecording) -> StoreResult<(Recording, bool)> {
        let now = now_ms();
        let inserted = sqlx::query(
            "INSERT INTO recordings (id, sha256, kind, format, bytes, created_at, created_ms)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7) ON CONFLICT (sha256) DO NOTHING",
        )
        .bind(recording_id(&new.sha256))
        .bind(&new.sha256)
        .bind(new.kind)
        .bind(new.format)
        .bind(new.bytes)
        .bind(rfc3339(now))
        .bind(now)
        .execute(&self.pool)
        .await?
        .rows_affected()
            == 1;
        let row = sqlx::query("SELECT * FROM recordings WHERE sha256 = ?1")
            .bind(&new.sha256)
            .fetch_one(&self.pool)
            .await?;
        Ok((recording_from_row(&row)?, inserted))
    }

    /// The recording `id`.
    ///
    /// # Errors
    /// The database failed.
    pub async fn recording(&self, id: &str) -> StoreResult<Option<Recording>> {
        let row = sqlx::query("SELECT * FROM recordings WHERE id = ?1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(recording_from_row).transpose()
    }

    /// Deletes a recording, its file and its jobs (with their results); refused while one of
    /// its jobs is queued or running.
    ///
    /// # Errors
    /// The database failed.
    pub async fn delete_recording(&self, id: &str) -> StoreResult<Deleted> {
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let Some(sha256) =
            sqlx::query_scalar::<_, String>("SELECT sha256 FROM recordings WHERE id = ?1")
                .bind(id)
                .fetch_optional(&mut *tx)
                .await?
        else {
            return Ok(Deleted::NotFound);
        };
        let active: i64 = sqlx::query_scalar(
            "SELECT count(*) FROM jobs WHERE recording_id = ?1 AND state IN ('queued', 'running')",
        )
        .bind(id)
        .fetch_one(&mut *tx)
        .await?;
        if active > 0 {
            return Ok(Deleted::InUse(format!(
                "{active} job(s) of this recording are queued or running; cancel them first"
            )));
        }
        sqlx::query("DELETE FROM jobs WHERE recording_id = ?1")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        sqlx::query("DELETE FROM recordings WHERE id = ?1")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        let path = self.recording_path(&sha256);
        match std::fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(StoreError::Io { path, source: e });
            }
            _ => {}
        }
        Ok(Deleted::Done)
    }

    /// Queues a job, honouring the Idempotency-Key and the queue's capacity.
    ///
    /// # Errors
    /// The database failed.
    pub async fn submit(&self, new: &NewJob) -> StoreResult<Submitted> {
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        if let Some((key, hash)) = &new.idempotency {
            let seen =
                sqlx::query("SELECT request_sha256, job_id FROM idempotency_keys WHERE key = ?1")
                    .bind(key)
                    .fetch_optional(&mut *tx)
                    .await?;
            if let Some(seen) = seen {
                let first_hash: String = seen.try_get("request_sha256")?;
                if &first_hash != hash {
                    return Ok(Submitted::KeyReused);
                }
                let job_id: String = seen.try_get("job_id")?;
                return Ok(match fetch_job(&mut *tx, &job_id).await? {
                    Some(job) => Submitted::Replayed(job),
                    None => Submitted::KeyReused,
                });
            }
        }
        let recording: Option<i64> = sqlx::query_scalar("SELECT 1 FROM recordings WHERE id = ?1")
            .bind(&new.recording_id)
            .fetch_optional(&mut *tx)
            .await?;
        if recording.is_none() {
            return Ok(Submitted::NoRecording);
        }
        let queued: i64 = sqlx::query_scalar("SELECT count(*) FROM jobs WHERE state = 'queued'")
            .fetch_one(&mut *tx)
            .await?;
        if queued >= new.max_queued {
            return Ok(Submitted::QueueFull);
        }
        let id = new_id("job");
        let now = now_ms();
        sqlx::query(
            "INSERT INTO jobs (id, recording_id, state, max_attempts, params, truth, created_at, created_ms)
             VALUES (?1, ?2, 'queued', ?3, ?4, ?5, ?6, ?7)",
        )
        .bind(&id)
        .bind(&new.recording_id)
        .bind(new.max_attempts)
        .bind(new.params.to_string())
        .bind(&new.truth)
        .bind(rfc3339(now))
        .bind(now)
        .execute(&mut *tx)
        .await?;
        if let Some((key, hash)) = &new.idempotency {
            sqlx::query(
                "INSERT INTO idempotency_keys (key, request_sha256, job_id, created_at) VALUES (?1, ?2, ?3, ?4)",
            )
            .bind(key)
            .bind(hash)
            .bind(&id)
            .bind(rfc3339(now))
            .execute(&mut *tx)
            .await?;
        }
        let job = fetch_job(&mut *tx, &id).await?;
        tx.commit().await?;
        self.changed(&id);
        Ok(job.map_or(Submitted::NoRecording, Submitted::Created))
    }

    /// The job `id`.
    ///
    /// # Errors
    /// The database failed, or the row is damaged.
    pub async fn job(&self, id: &str) -> StoreResult<Option<Job>> {
        fetch_job(&self.pool, id).await
    }

    /// A page of jobs, newest first. `after` is the previous page's token.
    ///
    /// # Errors
    /// The database failed, or a row is damaged.
    pub async fn list_jobs(
        &self,
        filter: &JobFilter,
        after: Option<i64>,
        page_size: i64,
    ) -> StoreResult<Page<Job>> {
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT seq, {JOB_COLUMNS} FROM jobs
             WHERE (?1 IS NULL OR state = ?1) AND (?2 IS NULL OR topology = ?2)
               AND (?3 IS NULL OR created_ms >= ?3) AND (?4 IS NULL OR created_ms < ?4)
               AND (?5 IS NULL OR recording_id = ?5) AND (?6 IS NULL OR seq < ?6)
             ORDER BY seq DESC LIMIT ?7"
        )))
        .bind(filter.state.map(JobState::as_str))
        .bind(&filter.topology)
        .bind(filter.created_since_ms)
        .bind(filter.created_until_ms)
        .bind(&filter.recording_id)
        .bind(after)
        .bind(page_size + 1)
        .fetch_all(&self.pool)
        .await?;
        let more = rows.len() as i64 > page_size;
        let mut items = Vec::with_capacity(rows.len());
        let mut last_seq = None;
        for row in rows.iter().take(page_size as usize) {
            items.push(job_from_row(row)?);
            last_seq = Some(row.try_get::<i64, _>("seq")?);
        }
        Ok(Page {
            items,
            next_page_token: if more {
                last_seq.map(|s| s.to_string())
            } else {
                None
            },
        })
    }

    /// Cancels a job: a queued one at once, a running one within a second (the request is
    /// recorded, its worker sees it at the next heartbeat and raises the analysis's cancel
    /// flag). A final job is left
    /// as it is. Returns the job as it now stands.
    ///
    /// # Errors
    /// The database failed.
    pub async fn cancel(&self, id: &str) -> StoreResult<Option<Job>> {
        let now = now_ms();
        sqlx::query(
            "UPDATE jobs SET
                state = CASE state WHEN 'queued' THEN 'cancelled' ELSE state END,
                finished_at = CASE state WHEN 'queued' THEN ?2 ELSE finished_at END,
                error = CASE state WHEN 'queued' THEN 'cancelled by a client' ELSE error END,
                cancel_requested = CASE state WHEN 'running' THEN 1 ELSE cancel_requested END
             WHERE id = ?1",
        )
        .bind(id)
        .bind(rfc3339(now))
        .execute(&self.pool)
        .await?;
        self.changed(id);
        self.job(id).await
    }

    /// Deletes a job and its results; refused while it runs.
    ///
    /// # Errors
    /// The database failed.
    pub async fn delete_job(&self, id: &str) -> StoreResult<Deleted> {
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let state: Option<String> = sqlx::query_scalar("SELECT state FROM jobs WHERE id = ?1")
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
        match state.as_deref() {
            None => return Ok(Deleted::NotFound),
            Some("running") => {
                return Ok(Deleted::InUse(
                    "the job is running; cancel it first".to_string(),
                ));
            }
            Some(_) => {}
        }
        sqlx::query("DELETE FROM jobs WHERE id = ?1")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        self.changed(id);
        Ok(Deleted::Done)
    }

    /// Claims the oldest queued job for `owner` with a lease of `lease`. A quarantined job (one
    /// that crashed before) is claimed only when no job is running, and while it runs nothing
    /// else is claimed.
    ///
    /// # Errors
    /// The database failed, or the row is damaged.
    pub async fn claim(&self, owner: &str, lease: Duration) -> StoreResult<Option<Claimed>> {
        let now = now_ms();
        let row = sqlx::query(
            "UPDATE jobs SET state = 'running', attempts = attempts + 1, lease_owner = ?1,
                 lease_expires_ms = ?2, started_at = COALESCE(started_at, ?3), stage = NULL,
                 progress = 0
             WHERE seq = (SELECT seq FROM jobs q WHERE q.state = 'queued'
                              AND (q.crashes = 0
                                   OR NOT EXISTS (SELECT 1 FROM jobs r WHERE r.state = 'running'))
                          ORDER BY q.seq LIMIT 1)
               AND NOT EXISTS (SELECT 1 FROM jobs r WHERE r.state = 'running' AND r.crashes > 0)
             RETURNING id, recording_id, params, truth, attempts",
        )
        .bind(owner)
        .bind(now + lease.as_millis() as i64)
        .bind(rfc3339(now))
        .fetch_optional(&self.pool)
        .await?;
        let Some(row) = row else { return Ok(None) };
        let id: String = row.try_get("id")?;
        self.changed(&id);
        let recording_id: String = row.try_get("recording_id")?;
        let rec = sqlx::query("SELECT sha256, kind FROM recordings WHERE id = ?1")
            .bind(&recording_id)
            .fetch_one(&self.pool)
            .await?;
        let params: String = row.try_get("params")?;
        Ok(Some(Claimed {
            params: serde_json::from_str(&params).map_err(|e| StoreError::Damaged {
                what: "params",
                id: id.clone(),
                detail: e.to_string(),
            })?,
            truth: row.try_get("truth")?,
            attempt: row.try_get("attempts")?,
            sha256: rec.try_get("sha256")?,
            kind: rec.try_get("kind")?,
            id,
        }))
    }

    /// Renews `owner`'s lease on a running job and records its stage and progress.
    ///
    /// # Errors
    /// The database failed.
    pub async fn heartbeat(
        &self,
        id: &str,
        owner: &str,
        lease: Duration,
        stage: Option<&str>,
        progress: f64,
    ) -> StoreResult<Beat> {
        let cancel: Option<i64> = sqlx::query_scalar(
            "UPDATE jobs SET lease_expires_ms = ?3, stage = COALESCE(?4, stage), progress = ?5
             WHERE id = ?1 AND lease_owner = ?2 AND state = 'running'
             RETURNING cancel_requested",
        )
        .bind(id)
        .bind(owner)
        .bind(now_ms() + lease.as_millis() as i64)
        .bind(stage)
        .bind(progress)
        .fetch_optional(&self.pool)
        .await?;
        if cancel.is_some() {
            self.changed(id);
        }
        Ok(match cancel {
            None => Beat::Lost,
            Some(0) => Beat::Held,
            Some(_) => Beat::CancelRequested,
        })
    }

    /// Leaves a job as `outcome` says, if `owner` still holds it; `false` when it does not (the
    /// lease ran out and the job went back to the queue), in which case nothing is written.
    ///
    /// # Errors
    /// The database failed.
    pub async fn finish(&self, id: &str, owner: &str, outcome: Outcome<'_>) -> StoreResult<bool> {
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let held: Option<i64> = sqlx::query_scalar(
            "SELECT 1 FROM jobs WHERE id = ?1 AND lease_owner = ?2 AND state = 'running'",
        )
        .bind(id)
        .bind(owner)
        .fetch_optional(&mut *tx)
        .await?;
        if held.is_none() {
            return Ok(false);
        }
        let now = rfc3339(now_ms());
        let done = "lease_owner = NULL, lease_expires_ms = NULL";
        match outcome {
            Outcome::Succeeded {
                report,
                report_json,
                tracks_csv,
            } => {
                write_results(&mut tx, id, report, report_json, tracks_csv).await?;
                let verdict = serde_json::to_string(&report.verdict).unwrap_or_default();
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE jobs SET state = 'succeeded', progress = 1, error = NULL, finished_at = ?2,
                         topology = ?3, verdict = ?4, drones = ?5, duration_s = ?6, {done}
                     WHERE id = ?1"
                )))
                .bind(id)
                .bind(&now)
                .bind(report.verdict.topology.as_str())
                .bind(verdict)
                .bind(report.input.drones as i64)
                .bind(report.input.duration_s)
                .execute(&mut *tx)
                .await?;
            }
            Outcome::Failed(error) => {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE jobs SET state = 'failed', error = ?2, finished_at = ?3, {done} WHERE id = ?1"
                )))
                .bind(id)
                .bind(error)
                .bind(&now)
                .execute(&mut *tx)
                .await?;
            }
            Outcome::Cancelled => {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE jobs SET state = 'cancelled', error = 'cancelled by a client',
                         finished_at = ?2, {done} WHERE id = ?1"
                )))
                .bind(id)
                .bind(&now)
                .execute(&mut *tx)
                .await?;
            }
            Outcome::Requeued => {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE jobs SET state = 'queued', attempts = max(attempts - 1, 0), stage = NULL,
                         progress = 0, {done} WHERE id = ?1"
                )))
                .bind(id)
                .execute(&mut *tx)
                .await?;
            }
        }
        tx.commit().await?;
        self.changed(id);
        Ok(true)
    }

    /// Puts running jobs whose lease ran out back in the queue, quarantined (see
    /// [`Store::claim`]), or fails them when they had crashed before or used every attempt
    /// (cancels them when a cancel was asked). Returns how many it touched.
    ///
    /// # Errors
    /// The database failed.
    pub async fn rescue(&self) -> StoreResult<u64> {
        self.rescue_expiring_before(now_ms()).await
    }

    /// [`Store::rescue`] for every running job, whatever its lease: at start-up, when this
    /// process holds the data dir's lock, every job still `running` lost its worker with the
    /// process before, and waiting for its lease would let other jobs be claimed first.
    ///
    /// # Errors
    /// The database failed.
    pub async fn rescue_orphans(&self) -> StoreResult<u64> {
        self.rescue_expiring_before(i64::MAX).await
    }

    async fn rescue_expiring_before(&self, cutoff: i64) -> StoreResult<u64> {
        let now = now_ms();
        let done = sqlx::query(
            "UPDATE jobs SET
                 crashes = crashes + 1,
                 state = CASE WHEN cancel_requested = 1 THEN 'cancelled'
                              WHEN crashes >= 1 OR attempts >= max_attempts THEN 'failed'
                              ELSE 'queued' END,
                 error = CASE WHEN cancel_requested = 1 THEN 'cancelled by a client'
                              WHEN crashes >= 1
                              THEN 'the worker running it stopped responding twice, the second \
                                    time with the job running alone: not tried again'
                              WHEN attempts >= max_attempts
                              THEN 'the worker running it stopped responding, ' || attempts || ' time(s)'
                              ELSE error END,
                 finished_at = CASE WHEN cancel_requested = 1 OR crashes >= 1
                                         OR attempts >= max_attempts
                                    THEN ?2 ELSE finished_at END,
                 lease_owner = NULL, lease_expires_ms = NULL, stage = NULL, progress = 0
             WHERE state = 'running' AND lease_expires_ms < ?1",
        )
        .bind(cutoff)
        .bind(rfc3339(now))
        .execute(&self.pool)
        .await?;
        if done.rows_affected() > 0 {
            self.changed(ANY_JOB);
        }
        Ok(done.rows_affected())
    }

    /// The report of a succeeded job, verbatim.
    ///
    /// # Errors
    /// The database failed.
    pub async fn report(&self, id: &str) -> StoreResult<Option<String>> {
        Ok(
            sqlx::query_scalar("SELECT report FROM reports WHERE job_id = ?1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?,
        )
    }

    /// The tracks a succeeded job used, CSV.
    ///
    /// # Errors
    /// The database failed.
    pub async fn tracks_csv(&self, id: &str) -> StoreResult<Option<Vec<u8>>> {
        Ok(
            sqlx::query_scalar("SELECT tracks_csv FROM reports WHERE job_id = ?1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?,
        )
    }

    /// The turn events of a job, in the report's order; only `drone`'s when given.
    ///
    /// # Errors
    /// The database failed.
    pub async fn turns(&self, id: &str, drone: Option<&str>) -> StoreResult<Vec<StoredTurn>> {
        let rows = sqlx::query(
            "SELECT drone, t, x, y, z, angle_deg FROM turn_events
             WHERE job_id = ?1 AND (?2 IS NULL OR drone = ?2) ORDER BY n",
        )
        .bind(id)
        .bind(drone)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(StoredTurn {
                    drone: r.try_get("drone")?,
                    t: r.try_get("t")?,
                    x: r.try_get("x")?,
                    y: r.try_get("y")?,
                    z: r.try_get("z")?,
                    angle_deg: r.try_get("angle_deg")?,
                })
            })
            .collect()
    }

    /// How many rows each result table holds for a job: a rerun must not add to them.
    ///
    /// # Errors
    /// The database failed.
    pub async fn result_rows(&self, id: &str) -> StoreResult<BTreeMap<&'static str, i64>> {
        let mut out = BTreeMap::new();
        for (table, sql) in [
            ("reports", "SELECT count(*) FROM reports WHERE job_id = ?1"),
            (
                "turn_events",
                "SELECT count(*) FROM turn_events WHERE job_id = ?1",
            ),
            (
                "graph_edges",
                "SELECT count(*) FROM graph_edges WHERE job_id = ?1",
            ),
            (
                "graph_metrics",
                "SELECT count(*) FROM graph_metrics WHERE job_id = ?1",
            ),
            (
                "verdicts",
                "SELECT count(*) FROM verdicts WHERE job_id = ?1",
            ),
            (
                "segments",
                "SELECT count(*) FROM segments WHERE job_id = ?1",
            ),
        ] {
            let n: i64 = sqlx::query_scalar(sql)
                .bind(id)
                .fetch_one(&self.pool)
                .await?;
            out.insert(table, n);
        }
        Ok(out)
    }

    /// Number of jobs in each state.
    ///
    /// # Errors
    /// The database failed.
    pub async fn jobs_by_state(&self) -> StoreResult<BTreeMap<String, i64>> {
        let mut out: BTreeMap<String, i64> = JobState::ALL
            .iter()
            .map(|s| (s.as_str().to_string(), 0))
            .collect();
        let rows = sqlx::query("SELECT state, count(*) AS n FROM jobs GROUP BY state")
            .fetch_all(&self.pool)
            .await?;
        for r in rows {
            out.insert(r.try_get("state")?, r.try_get("n")?);
        }
        Ok(out)
    }

    /// Counts for `/v1/stats`: over jobs created in `[since, until)`, bucketed by `bucket_ms`.
    ///
    /// # Errors
    /// The database failed.
    pub async fn stats(
        &self,
        since_ms: Option<i64>,
        until_ms: Option<i64>,
        bucket_ms: i64,
    ) -> StoreResult<Stats> {
        let mut stats = Stats {
            jobs_by_state: JobState::ALL
                .iter()
                .map(|s| (s.as_str().to_string(), 0))
                .collect(),
            ..Stats::default()
        };
        let rows = sqlx::query(
            "SELECT created_ms / ?3 AS bucket, state, topology, count(*) AS n FROM jobs
             WHERE (?1 IS NULL OR created_ms >= ?1) AND (?2 IS NULL OR created_ms < ?2)
             GROUP BY bucket, state, topology ORDER BY bucket",
        )
        .bind(since_ms)
        .bind(until_ms)
        .bind(bucket_ms)
        .fetch_all(&self.pool)
        .await?;
        for r in rows {
            let bucket: i64 = r.try_get("bucket")?;
            let state: String = r.try_get("state")?;
            let topology: Option<String> = r.try_get("topology")?;
            let n: i64 = r.try_get("n")?;
            *stats.jobs_by_state.entry(state.clone()).or_default() += n;
            let start = rfc3339(bucket * bucket_ms);
            if stats.over_time.last().is_none_or(|b| b.start != start) {
                stats.over_time.push(StatsBucket {
                    start,
                    ..StatsBucket::default()
                });
            }
            if let Some(b) = stats.over_time.last_mut() {
                b.jobs += n;
                *b.by_state.entry(state.clone()).or_default() += n;
                if let (Some(topology), "succeeded") = (&topology, state.as_str()) {
                    *b.by_topology.entry(topology.clone()).or_default() += n;
                    *stats
                        .verdicts_by_topology
                        .entry(topology.clone())
                        .or_default() += n;
                }
            }
        }
        Ok(stats)
    }
}

/// The job `id`, read through the pool or inside a transaction.
async fn fetch_job<'e, E>(executor: E, id: &str) -> StoreResult<Option<Job>>
where
    E: sqlx::Executor<'e, Database = Sqlite>,
{
    let row = sqlx::query(sqlx::AssertSqlSafe(format!(
        "SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?1"
    )))
    .bind(id)
    .fetch_optional(executor)
    .await?;
    row.as_ref().map(job_from_row).transpose()
}

/// Replaces a job's result rows with `report`'s.
async fn write_results(
    tx: &mut Transaction<'static, Sqlite>,
    id: &str,
    report: &Report,
    report_json: &str,
    tracks_csv: &[u8],
) -> StoreResult<()> {
    for sql in [
        "DELETE FROM reports WHERE job_id = ?1",
        "DELETE FROM turn_events WHERE job_id = ?1",
        "DELETE FROM graph_edges WHERE job_id = ?1",
        "DELETE FROM graph_metrics WHERE job_id = ?1",
        "DELETE FROM verdicts WHERE job_id = ?1",
        "DELETE FROM segments WHERE job_id = ?1",
    ] {
        sqlx::query(sql).bind(id).execute(&mut **tx).await?;
    }
    sqlx::query("INSERT INTO reports (job_id, report, tracks_csv) VALUES (?1, ?2, ?3)")
        .bind(id)
        .bind(report_json)
        .bind(tracks_csv)
        .execute(&mut **tx)
        .await?;
    for (n, turn) in report.turns.iter().enumerate() {
        sqlx::query(
            "INSERT INTO turn_events (job_id, n, drone, t, x, y, z, angle_deg)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        )
        .bind(id)
        .bind(n as i64)
        .bind(&turn.drone)
        .bind(turn.t)
        .bind(turn.x)
        .bind(turn.y)
        .bind(turn.z)
        .bind(turn.angle_deg)
        .execute(&mut **tx)
        .await?;
    }
    for e in &report.graph.edges {
        sqlx::query(
            "INSERT INTO graph_edges (job_id, source, target, weight, support, lag_s)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
        )
        .bind(id)
        .bind(&e.source)
        .bind(&e.target)
        .bind(e.weight)
        .bind(e.support as f64)
        .bind(e.lag_s)
        .execute(&mut **tx)
        .await?;
    }
    let m = &report.graph.metrics;
    sqlx::query(
        "INSERT INTO graph_metrics (job_id, density, clustering, degree) VALUES (?1, ?2, ?3, ?4)",
    )
    .bind(id)
    .bind(m.density)
    .bind(m.clustering)
    .bind(serde_json::to_string(&m.degree).unwrap_or_default())
    .execute(&mut **tx)
    .await?;
    let v = &report.verdict;
    sqlx::query(
        "INSERT INTO verdicts (job_id, topology, confidence, scores, signature, share, episodes)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
    )
    .bind(id)
    .bind(v.topology.as_str())
    .bind(v.confidence)
    .bind(serde_json::to_string(&v.scores).unwrap_or_default())
    .bind(serde_json::to_string(&report.pattern.signature).unwrap_or_default())
    .bind(report.pattern.share)
    .bind(report.pattern.episodes as i64)
    .execute(&mut **tx)
    .await?;
    for (n, s) in report.segments.iter().enumerate() {
        sqlx::query(
            "INSERT INTO segments (job_id, n, start_s, end_s, topology, confidence)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
        )
        .bind(id)
        .bind(n as i64)
        .bind(s.start_s)
        .bind(s.end_s)
        .bind(s.topology.as_str())
        .bind(s.confidence)
        .execute(&mut **tx)
        .await?;
    }
    Ok(())
}
