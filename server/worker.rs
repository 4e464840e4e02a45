//! The worker pool: each worker claims a queued job, runs the whole pipeline on a blocking
//! thread (so the async runtime stays free for requests), keeps the job's lease alive and its
//! stage and progress current, and leaves the job in a final state. A rescuer puts back the jobs
//! of workers that died.
//!
//! Shutdown: workers stop claiming at once; a running job gets the grace period to finish, then
//! is stopped (the analysis looks at its cancel flag inside its long loops, so within a second)
//! and put back in the queue, its attempt not counted. A job that runs past the job timeout is
//! stopped the same way and fails.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use swarmtopo_pipeline::analysis::AnalysisError;
use swarmtopo_pipeline::tracks::tracks_to_export_csv;
use swarmtopo_pipeline::{Params, Truth};
use tokio::sync::{Notify, watch};
use tokio::task::JoinSet;

use crate::analyze::{Input, InputError, report_from};
use crate::error::{MAX_DETAIL_BYTES, cut};
use crate::metrics::Metrics;
use crate::store::{Beat, Claimed, Outcome, Store, new_id};
use swarmtopo_pipeline::vision::DetectorKind;

/// How an idle worker waits between looks at the queue when nothing wakes it.
const IDLE_POLL: Duration = Duration::from_millis(500);

/// Longest time between heartbeats of a running job: also how long a cancel takes to reach it.
const MAX_BEAT: Duration = Duration::from_secs(1);

/// The pool's settings.
#[derive(Debug, Clone)]
pub struct PoolSettings {
    /// Workers, each running one job at a time.
    pub workers: usize,
    /// How long a claim holds without a heartbeat; a job whose worker is silent that long is
    /// run again.
    pub lease: Duration,
    /// How long a running job may take to finish once shutdown starts.
    pub shutdown_grace: Duration,
    /// The detector stereo clips are analysed with.
    pub detector: DetectorKind,
    /// Memory budget of one analysis, bytes ([`Params::memory_budget_bytes`]).
    pub memory_budget_bytes: u64,
    /// Longest a job may run; one that runs past it is stopped and fails (none: no limit).
    pub job_timeout: Option<Duration>,
    /// Most pixels a stereo clip's frames may have ([`Params::max_frame_pixels`]).
    pub max_frame_pixels: u64,
}

/// What the pool shares with the API.
#[derive(Debug, Clone)]
pub struct PoolHandle {
    /// Wakes an idle worker (a job was queued).
    pub wake: Arc<Notify>,
}

/// Why a job was stopped before it finished.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StopReason {
    Client,
    Shutdown,
    LeaseLost,
    Timeout,
}

/// Starts the workers and the rescuer. They stop when `shutdown` turns true; the returned set
/// completes once every running job is at a safe point.
pub fn spawn(
    store: Store,
    settings: PoolSettings,
    metrics: Arc<Metrics>,
    shutdown: watch::Receiver<bool>,
) -> (PoolHandle, JoinSet<()>) {
    let wake = Arc::new(Notify::new());
    let mut set = JoinSet::new();
    for _ in 0..settings.workers {
        let worker = Worker {
            store: store.clone(),
            settings: settings.clone(),
            metrics: metrics.clone(),
            owner: new_id("worker"),
            wake: wake.clone(),
            shutdown: shutdown.clone(),
        };
        set.spawn(worker.run());
    }
    set.spawn(rescuer(store, settings.lease, wake.clone(), shutdown));
    (PoolHandle { wake }, set)
}

/// Completes at `deadline`, never without one.
pub(crate) async fn sleep_until(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

/// Completes once shutdown has begun.
pub(crate) async fn stopped(shutdown: &mut watch::Receiver<bool>) {
    let _ = shutdown.wait_for(|s| *s).await;
}

/// Every half lease, puts back the jobs whose lease ran out.
async fn rescuer(
    store: Store,
    lease: Duration,
    wake: Arc<Notify>,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut tick = tokio::time::interval(lease / 2);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stopped(&mut shutdown) => return,
        }
        match store.rescue().await {
            Ok(0) => {}
            Ok(n) => {
                tracing::warn!(jobs = n, "rescued jobs whose worker stopped responding");
                wake.notify_waiters();
            }
            Err(e) => tracing::error!(error = %e, "rescuing jobs"),
        }
    }
}

struct Worker {
    store: Store,
    settings: PoolSettings,
    metrics: Arc<Metrics>,
    owner: String,
    wake: Arc<Notify>,
    shutdown: watch::Receiver<bool>,
}

impl Worker {
    async fn run(mut self) {
        loop {
            if *self.shutdown.borrow() {
                return;
            }
            let wake = self.wake.clone();
            let woken = wake.notified();
            match self.store.claim(&self.owner, self.settings.lease).await {
                Ok(Some(job)) => {
                    self.run_job(job).await;
                    continue;
                }
                Ok(None) => {}
                Err(e) => tracing::error!(error = %e, "claiming a job"),
            }
            tokio::select! {
                _ = woken => {}
                _ = tokio::time::sleep(IDLE_POLL) => {}
                _ = stopped(&mut self.shutdown) => return,
            }
        }
    }

    async fn run_job(&mut self, job: Claimed) {
        let started = Instant::now();
        tracing::info!(job = %job.id, attempt = job.attempt, "job started");
        self.metrics.busy_workers.fetch_add(1, Ordering::Relaxed);
        let outcome = self.analyse(&job).await;
        self.metrics.busy_workers.fetch_sub(1, Ordering::Relaxed);
        let json;
        let (state, stored) = match &outcome {
            Finished::Report(report, csv) => {
                json = report.to_json();
                let o = Outcome::Succeeded {
                    report,
                    report_json: &json,
                    tracks_csv: csv,
                };
                ("succeeded", Some(o))
            }
            Finished::Failed(error) => (
                "failed",
                Some(Outcome::Failed(cut(error, MAX_DETAIL_BYTES))),
            ),
            Finished::Stopped(StopReason::Client) => ("cancelled", Some(Outcome::Cancelled)),
            Finished::Stopped(StopReason::Shutdown) => ("requeued", Some(Outcome::Requeued)),
            Finished::Stopped(StopReason::LeaseLost) => ("lease_lost", None),
            Finished::Stopped(StopReason::Timeout) => (
                "failed",
                Some(Outcome::Failed(format!(
                    "ran past the job timeout of {} s (--job-timeout-secs) and was stopped",
                    self.settings.job_timeout.unwrap_or_default().as_secs_f64()
                ))),
            ),
        };
        let succeeded = matches!(stored, Some(Outcome::Succeeded { .. }));
        let mut written = match stored {
            Some(o) => self.store.finish(&job.id, &self.owner, o).await,
            None => Ok(false),
        };
        // Results that cannot be stored (a full disk) fail the job instead of leaving it
        // running until its lease runs out and it is run again, to the same end.
        if let (true, Err(e)) = (succeeded, &written) {
            tracing::error!(job = %job.id, error = %e, "storing the job's results");
            let why = if e.is_disk_full() {
                "the results could not be stored: the server's disk is full".to_string()
            } else {
                cut(
                    &format!("the results could not be stored: {e}"),
                    MAX_DETAIL_BYTES,
                )
            };
            written = self
                .store
                .finish(&job.id, &self.owner, Outcome::Failed(why))
                .await;
        }
        match written {
            Ok(true) => {}
            Ok(false) => {
                tracing::warn!(job = %job.id, "lease lost: the job was handed to another worker")
            }
            Err(e) => tracing::error!(job = %job.id, error = %e, "storing the job's outcome"),
        }
        self.metrics.job_finished(state, started.elapsed());
        tracing::info!(job = %job.id, state, seconds = started.elapsed().as_secs_f64(), "job ended");
    }

    async fn analyse(&mut self, job: &Claimed) -> Finished {
        let path = self.store.recording_path(&job.sha256);
        // Bytes damaged or changed on disk since the upload are not analysed as if they were it.
        // The file is hashed in blocks and then analysed where it lies: a clip is read frame by
        // frame, never whole.
        let hashed = tokio::task::spawn_blocking({
            let path = path.clone();
            move || crate::upload::file_sha256(&path)
        })
        .await;
        match hashed {
            Ok(Ok(sha256)) if sha256 == job.sha256 => {}
            Ok(Ok(_)) => {
                return Finished::Failed(
                    "the recording's bytes on disk no longer match their SHA-256 (damaged or \
                     changed since the upload): upload the recording again to repair them"
                        .to_string(),
                );
            }
            Ok(Err(e)) => {
                return Finished::Failed(format!(
                    "the recording's bytes are gone ({e}): upload the recording again to restore them"
                ));
            }
            Err(e) => return Finished::Failed(format!("checking the recording: {e}")),
        }
        let params = match params_from_json(&job.params) {
            Ok(p) => Params {
                memory_budget_bytes: self.settings.memory_budget_bytes,
                max_frame_pixels: self.settings.max_frame_pixels,
                ..p
            },
            Err(e) => return Finished::Failed(e),
        };
        let truth = match job.truth.as_deref().map(|t| Truth::from_json(t.as_bytes())) {
            None => None,
            Some(Ok(t)) => Some(t),
            Some(Err(e)) => return Finished::Failed(format!("truth: {e}")),
        };
        let cancel = Arc::new(AtomicBool::new(false));
        let (progress_tx, mut progress_rx) = watch::channel(("parse", 0.0f64));
        let mut work = tokio::task::spawn_blocking({
            let cancel = cancel.clone();
            let detector = self.settings.detector.clone();
            move || {
                let (report, tracks) = report_from(
                    Input::File(&path),
                    &params,
                    &detector,
                    truth.as_ref(),
                    None,
                    &mut |stage, f| {
                        let _ = progress_tx.send((stage, f));
                    },
                    &cancel,
                )?;
                Ok::<_, InputError>((report, tracks_to_export_csv(&tracks).into_bytes()))
            }
        });
        let mut beat = tokio::time::interval((self.settings.lease / 3).min(MAX_BEAT));
        let mut stop: Option<StopReason> = None;
        let mut grace_until: Option<tokio::time::Instant> = None;
        let mut shutdown = self.shutdown.clone();
        let deadline = self
            .settings
            .job_timeout
            .map(|t| tokio::time::Instant::now() + t);
        let result = loop {
            let grace = sleep_until(grace_until);
            tokio::select! {
                result = &mut work => break result,
                changed = progress_rx.changed() => {
                    if changed.is_ok() {
                        self.beat(job, &progress_rx, &cancel, &mut stop).await;
                    }
                }
                _ = beat.tick() => self.beat(job, &progress_rx, &cancel, &mut stop).await,
                _ = stopped(&mut shutdown), if grace_until.is_none() => {
                    grace_until = Some(tokio::time::Instant::now() + self.settings.shutdown_grace);
                }
                _ = grace => {
                    stop.get_or_insert(StopReason::Shutdown);
                    cancel.store(true, Ordering::Relaxed);
                    grace_until = Some(tokio::time::Instant::now() + Duration::from_secs(3600));
                }
                _ = sleep_until(deadline), if stop.is_none() => {
                    stop = Some(StopReason::Timeout);
                    cancel.store(true, Ordering::Relaxed);
                }
            }
        };
        match result {
            Ok(Ok((report, csv))) => Finished::Report(Box::new(report), csv),
            Ok(Err(InputError::Analysis(AnalysisError::Cancelled(_)))) => {
                Finished::Stopped(stop.unwrap_or(StopReason::Client))
            }
            Ok(Err(e)) => Finished::Failed(e.to_string()),
            Err(e) => {
                tracing::error!(job = %job.id, error = %e, "the analysis panicked");
                Finished::Failed("internal error in the analysis".to_string())
            }
        }
    }

    /// Renews the lease with the latest progress; raises `cancel` when a client asked or the
    /// lease is lost.
    async fn beat(
        &self,
        job: &Claimed,
        progress: &watch::Receiver<(&'static str, f64)>,
        cancel: &AtomicBool,
        stop: &mut Option<StopReason>,
    ) {
        let (stage, fraction) = *progress.borrow();
        match self
            .store
            .heartbeat(
                &job.id,
                &self.owner,
                self.settings.lease,
                Some(stage),
                fraction,
            )
            .await
        {
            Ok(Beat::Held) => {}
            Ok(Beat::CancelRequested) => {
                stop.get_or_insert(StopReason::Client);
                cancel.store(true, Ordering::Relaxed);
            }
            Ok(Beat::Lost) => {
                stop.get_or_insert(StopReason::LeaseLost);
                cancel.store(true, Ordering::Relaxed);
            }
            Err(e) => tracing::error!(job = %job.id, error = %e, "heartbeat"),
        }
    }
}

enum Finished {
    Report(Box<swarmtopo_pipeline::Report>, Vec<u8>),
    Failed(String),
    Stopped(StopReason),
}

/// Analysis parameters from a JSON object of name to value (number, boolean or string).
///
/// # Errors
/// Not an object, a value of another type, or a name or value [`Params::set`] refuses; the
/// message names the parameter.
pub fn params_from_json(value: &serde_json::Value) -> Result<Params, String> {
    let mut params = Params::default();
    let serde_json::Value::Object(map) = value else {
        return Err("params: must be an object of parameter name to value".to_string());
    };
    for (name, v) in map {
        let text = match v {
            serde_json::Value::String(s) => s.clone(),
            serde_json::Value::Number(n) => n.to_string(),
            serde_json::Value::Bool(b) => b.to_string(),
            _ => {
                return Err(format!(
                    "params.{name}: must be a number, boolean or string"
                ));
            }
        };
        params
            .set(name, &text)
            .map_err(|e| format!("params.{name}: {e}"))?;
    }
    Ok(params)
}
