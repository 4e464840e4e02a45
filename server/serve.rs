//! `swarmtopo serve`: the analysis server. [`run`] takes the settings, a bound listener and a
//! shutdown future, so tests run it on port 0 and stop it when they like.

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use clap::Args;
use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::api::{ApiSettings, AppState, router};
use crate::http::HttpLimits;
use crate::metrics::Metrics;
use crate::store::Store;
use crate::worker::{self, PoolSettings};

/// Settings of `swarmtopo serve`; each is also read from the environment variable named.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on, for REST and gRPC (HTTP/1.1 and HTTP/2 on the one port).
    #[arg(long, env = "SWARMTOPO_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Folder of the database (swarmtopo.db) and the uploaded recordings; created on first
    /// start.
    #[arg(long, env = "SWARMTOPO_DATA_DIR", default_value = "swarmtopo-data")]
    pub data_dir: PathBuf,
    /// Workers running analyses at once (0: accept and queue jobs, run none). Default: the
    /// number of CPU cores.
    #[arg(long, env = "SWARMTOPO_WORKERS")]
    pub workers: Option<usize>,
    /// Bearer token required for uploads, job submission, cancel and delete (unset: open).
    #[arg(long, env = "SWARMTOPO_WRITE_TOKEN", hide_env_values = true)]
    pub write_token: Option<String>,
    /// Bearer token required for queries and /metrics; the write token is accepted too
    /// (unset: open).
    #[arg(long, env = "SWARMTOPO_READ_TOKEN", hide_env_values = true)]
    pub read_token: Option<String>,
    /// Stereo clips: detect drones with this YOLO-style ONNX model instead of the classical
    /// detector (needs a build with `--features onnx`).
    #[arg(long, env = "SWARMTOPO_DETECTOR_MODEL", value_name = "MODEL.onnx")]
    pub detector_model: Option<PathBuf>,
    /// Largest recording accepted, bytes (4 GiB: a stereo clip of 800×800 JPEG pairs at 15 fps
    /// is about 150 MB a minute).
    #[arg(long, env = "SWARMTOPO_MAX_UPLOAD_BYTES", default_value_t = 4 << 30)]
    pub max_upload_bytes: u64,
    /// Most jobs waiting in the queue; a submission past it is answered 429 with Retry-After.
    #[arg(long, env = "SWARMTOPO_MAX_QUEUED", default_value_t = 1000)]
    pub max_queued: i64,
    /// Starts a job gets (a worker that dies mid-job costs one) before it fails for good.
    #[arg(long, env = "SWARMTOPO_MAX_ATTEMPTS", default_value_t = 3)]
    pub max_attempts: i64,
    /// Seconds a worker's claim on a job holds without a heartbeat; a job whose worker is
    /// silent that long (killed, or its machine lost) is run again.
    #[arg(long, env = "SWARMTOPO_LEASE_SECS", default_value_t = 30.0)]
    pub lease_secs: f64,
    /// Seconds running jobs may take to finish on shutdown before they are stopped (within a
    /// second) and put back in the queue.
    #[arg(long, env = "SWARMTOPO_SHUTDOWN_GRACE_SECS", default_value_t = 30.0)]
    pub shutdown_grace_secs: f64,
    /// Most memory one analysis (a job or a LiveAnalyze window) may plan to hold, MiB: a job
    /// whose estimate is over it fails at once with an error naming the parameter and the
    /// limit, instead of exhausting the machine.
    #[arg(long, env = "SWARMTOPO_ANALYSIS_MEMORY_MIB", default_value_t = 4096)]
    pub analysis_memory_mib: u64,
    /// Longest one analysis may run, seconds (0: no limit): a job past it is stopped within a
    /// second and fails with an error saying so; a LiveAnalyze update past it ends the stream
    /// with DEADLINE_EXCEEDED.
    #[arg(long, env = "SWARMTOPO_JOB_TIMEOUT_SECS", default_value_t = 3600.0)]
    pub job_timeout_secs: f64,
    /// Most pixels in a stereo clip's frames (rig.json's width × height); a clip with larger
    /// frames is refused at upload with 422.
    #[arg(long, env = "SWARMTOPO_MAX_FRAME_PIXELS", default_value_t = swarmtopo_pipeline::clip::DEFAULT_MAX_FRAME_PIXELS)]
    pub max_frame_pixels: u64,
    /// Most LiveAnalyze streams at once; more are refused with RESOURCE_EXHAUSTED.
    #[arg(long, env = "SWARMTOPO_MAX_LIVE_STREAMS", default_value_t = 8)]
    pub max_live_streams: usize,
    /// Seconds a client has to send its first bytes and each request's headers; an idle
    /// HTTP/1.1 connection is closed after it too.
    #[arg(long, env = "SWARMTOPO_HEADER_TIMEOUT_SECS", default_value_t = 10.0)]
    pub header_timeout_secs: f64,
    /// Seconds a REST request's body may go without sending data (a stalled upload gets 408).
    #[arg(long, env = "SWARMTOPO_BODY_TIMEOUT_SECS", default_value_t = 30.0)]
    pub body_timeout_secs: f64,
    /// Most connections open at once; past it new connections are closed at once (keep the
    /// process's file-descriptor limit above it).
    #[arg(long, env = "SWARMTOPO_MAX_CONNECTIONS", default_value_t = 1000)]
    pub max_connections: usize,
    /// Log filter (tracing's env-filter syntax, e.g. `info` or `swarmtopo=debug`).
    #[arg(long, env = "SWARMTOPO_LOG", default_value = "info")]
    pub log: String,
}

impl ServeArgs {
    /// Checks the settings that clap cannot.
    ///
    /// # Errors
    /// A setting out of range, named.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.lease_secs.is_finite() && self.lease_secs >= 0.2,
            "--lease-secs must be at least 0.2, got {}",
            self.lease_secs
        );
        anyhow::ensure!(
            self.shutdown_grace_secs.is_finite() && self.shutdown_grace_secs >= 0.0,
            "--shutdown-grace-secs must be 0 or more, got {}",
            self.shutdown_grace_secs
        );
        anyhow::ensure!(
            self.job_timeout_secs.is_finite() && self.job_timeout_secs >= 0.0,
            "--job-timeout-secs must be 0 (no limit) or more, got {}",
            self.job_timeout_secs
        );
        anyhow::ensure!(
            self.analysis_memory_mib >= 1,
            "--analysis-memory-mib must be at least 1"
        );
        for (name, secs) in [
            ("--header-timeout-secs", self.header_timeout_secs),
            ("--body-timeout-secs", self.body_timeout_secs),
        ] {
            anyhow::ensure!(
                secs.is_finite() && secs >= 0.1,
                "{name} must be at least 0.1, got {secs}"
            );
        }
        anyhow::ensure!(
            self.max_connections >= 1,
            "--max-connections must be at least 1"
        );
        anyhow::ensure!(self.max_queued >= 1, "--max-queued must be at least 1");
        anyhow::ensure!(self.max_attempts >= 1, "--max-attempts must be at least 1");
        anyhow::ensure!(
            self.max_upload_bytes >= 1,
            "--max-upload-bytes must be at least 1"
        );
        for (name, token) in [
            ("--write-token", &self.write_token),
            ("--read-token", &self.read_token),
        ] {
            if let Some(t) = token {
                anyhow::ensure!(!t.trim().is_empty(), "{name} is empty");
            }
        }
        Ok(())
    }

    fn job_timeout(&self) -> Option<Duration> {
        (self.job_timeout_secs > 0.0).then(|| Duration::from_secs_f64(self.job_timeout_secs))
    }

    fn workers(&self) -> usize {
        self.workers.unwrap_or_else(|| {
            std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
        })
    }
}

/// How long connections get to close past the shutdown grace.
const DRAIN_MARGIN: Duration = Duration::from_secs(5);

/// Serves until `shutdown` completes: opens the store (running migrations), starts the
/// workers, serves HTTP on `listener`; then stops accepting, lets requests in flight finish
/// and running jobs reach a safe point, and closes the database.
///
/// # Errors
/// Bad settings, or a data dir or database that cannot be opened.
pub async fn run(
    args: &ServeArgs,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    args.validate()?;
    let store = Store::open(&args.data_dir)
        .await
        .with_context(|| format!("opening the data dir {}", args.data_dir.display()))?;
    // This process holds the data dir: jobs left running were its predecessor's.
    let orphans = store
        .rescue_orphans()
        .await
        .context("rescuing orphaned jobs")?;
    if orphans > 0 {
        tracing::warn!(
            jobs = orphans,
            "jobs left running by a previous process were put back"
        );
    }
    let (stop_tx, stop_rx) = watch::channel(false);
    let metrics = Arc::new(Metrics::default());
    let workers = args.workers();
    let detector = crate::analyze::detector_from(args.detector_model.as_deref())?;
    let (pool, mut tasks) = worker::spawn(
        store.clone(),
        PoolSettings {
            workers,
            lease: Duration::from_secs_f64(args.lease_secs),
            shutdown_grace: Duration::from_secs_f64(args.shutdown_grace_secs),
            detector,
            memory_budget_bytes: args.analysis_memory_mib << 20,
            job_timeout: args.job_timeout(),
            max_frame_pixels: args.max_frame_pixels,
        },
        metrics.clone(),
        stop_rx.clone(),
    );
    let state = AppState::new(
        store.clone(),
        ApiSettings {
            max_upload_bytes: args.max_upload_bytes,
            max_queued: args.max_queued,
            max_attempts: args.max_attempts,
            workers,
            write_token: args.write_token.clone(),
            read_token: args.read_token.clone(),
            memory_budget_bytes: args.analysis_memory_mib << 20,
            job_timeout: args.job_timeout(),
            body_timeout: Duration::from_secs_f64(args.body_timeout_secs),
            max_frame_pixels: args.max_frame_pixels,
        },
        pool.wake,
        metrics,
        stop_rx.clone(),
    );
    let app = router(
        state.clone(),
        crate::grpc::routes(state, args.max_live_streams)?,
    );
    tracing::info!(
        addr = %listener.local_addr()?,
        data_dir = %args.data_dir.display(),
        workers,
        "serving"
    );
    let server = crate::http::serve(
        listener,
        app,
        HttpLimits {
            header_timeout: Duration::from_secs_f64(args.header_timeout_secs),
            max_connections: args.max_connections,
            // Requests in flight may wait on jobs that get the grace period.
            drain: Duration::from_secs_f64(args.shutdown_grace_secs) + DRAIN_MARGIN,
        },
        stop_rx.clone(),
    );
    let signal = tokio::spawn(async move {
        shutdown.await;
        tracing::info!("shutting down: running jobs get their grace period");
        let _ = stop_tx.send(true);
    });
    server.await;
    while let Some(done) = tasks.join_next().await {
        if let Err(e) = done {
            tracing::error!(error = %e, "a worker ended abnormally");
        }
    }
    signal.abort();
    store.close().await;
    tracing::info!("stopped");
    Ok(())
}

/// Runs `swarmtopo serve` until SIGINT or SIGTERM.
///
/// # Errors
/// Bad settings, an address that cannot be bound, or a data dir that cannot be opened.
pub fn run_cli(args: &ServeArgs) -> anyhow::Result<()> {
    args.validate()?;
    let filter = tracing_subscriber::EnvFilter::try_new(&args.log)
        .with_context(|| format!("--log {:?}", args.log))?;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async {
        let listener = TcpListener::bind(args.listen)
            .await
            .with_context(|| format!("listening on {}", args.listen))?;
        run(args, listener, shutdown_signal()).await
    })
}

/// Completes on SIGINT (Ctrl-C) or SIGTERM.
async fn shutdown_signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(_) => {
                    let _ = interrupt.await;
                    return;
                }
            };
        tokio::select! {
            _ = interrupt => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = interrupt.await;
    }
}
