//! The gRPC API (`proto/swarmtopo/v1/swarmtopo.proto`), served on the REST port: the same store,
//! jobs, tokens and errors as REST (`ApiError` becomes a `tonic::Status` in one place), plus
//! live analysis over a sliding window. Also grpc.health.v1 and server reflection.

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use axum::body::Bytes;
use futures_util::Stream;
use serde_json::Value;
use swarmtopo_pipeline::topology::cmp_labels;
use swarmtopo_pipeline::tracks::{RowWriter, Track, TrackFormat, TrackPoint as Point};
use swarmtopo_pipeline::{Params, Tracks, analyze};
use tokio::sync::{Semaphore, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::api::{
    AppState, ListQuery, check_submission, existing_job, finished_job, list_page, queue_job,
    token_accepted,
};
use crate::error::ApiError;
use crate::model::{Job, JobState};
use crate::store::ANY_JOB;
use crate::upload::{Format, keep_upload, save_stream};
use crate::worker::{params_from_json, stopped};
use swarmtopo_pipeline::analysis::AnalysisError;

/// The generated protobuf and gRPC code.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod pb {
    tonic::include_proto!("swarmtopo.v1");

    /// The encoded file descriptor set of `proto/`, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/swarmtopo_descriptor.bin"));
}

use pb::swarm_topology_server::{SwarmTopology, SwarmTopologyServer};

/// Largest message accepted or sent, bytes (a chunk of about 300 000 points).
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

/// Most gRPC calls in progress at once; more wait for a slot.
const MAX_CALLS: usize = 256;

/// How often WatchJob looks at the job without being told of a change (for changes made by
/// another server process on the same database).
const WATCH_POLL: Duration = Duration::from_secs(1);

/// Most points a LiveAnalyze window may hold (about 40 drones at 30 Hz for a 2-minute window
/// 30 times over); more is refused.
const MAX_LIVE_POINTS: usize = 5_000_000;

/// LiveAnalyze's default window and update period, seconds of swarm time.
const LIVE_WINDOW_S: f64 = 120.0;
const LIVE_EVERY_S: f64 = 10.0;

/// The gRPC routes, ready to merge with the REST router: the service, health and reflection,
/// with message-size and concurrency limits.
///
/// # Errors
/// The reflection service cannot read the descriptor set.
pub fn routes(app: AppState, max_live_streams: usize) -> anyhow::Result<axum::Router> {
    let service = SwarmTopologyServer::new(Grpc {
        app,
        live: Arc::new(Semaphore::new(max_live_streams)),
        max_live_streams,
    })
    .max_decoding_message_size(MAX_MESSAGE_BYTES)
    .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let (reporter, health) = tonic_health::server::health_reporter();
    tokio::spawn(async move {
        reporter.set_serving::<SwarmTopologyServer<Grpc>>().await;
    });
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    Ok(tonic::service::Routes::new(service)
        .add_service(health)
        .add_service(reflection)
        .into_axum_router()
        .layer(tower::limit::GlobalConcurrencyLimitLayer::new(MAX_CALLS)))
}

/// The service.
#[derive(Debug, Clone)]
pub struct Grpc {
    app: AppState,
    live: Arc<Semaphore>,
    max_live_streams: usize,
}

#[derive(Debug, Clone, Copy)]
enum Access {
    Read,
    Write,
}

impl Grpc {
    fn authorize<T>(&self, request: &Request<T>, access: Access) -> Result<(), Status> {
        let value = request
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok());
        let s = &self.app.settings;
        let (token, name) = match access {
            Access::Write => (&s.write_token, "write"),
            Access::Read => (&s.read_token, "read"),
        };
        let Some(token) = token else { return Ok(()) };
        let mut accepted = vec![token.as_str()];
        if matches!(access, Access::Read) {
            accepted.extend(s.write_token.as_deref());
        }
        if token_accepted(value, &accepted) {
            Ok(())
        } else {
            Err(ApiError::Unauthorized(name).into())
        }
    }
}

fn invalid(message: String) -> Status {
    Status::invalid_argument(crate::error::cut(&message, crate::error::MAX_DETAIL_BYTES))
}

/// One point of a chunk, from its rows or its columns.
#[derive(Debug, Clone, Copy)]
struct Pt<'a> {
    t: f64,
    id: &'a str,
    x: f64,
    y: f64,
    z: f64,
}

/// The points of a chunk, rows first, then columns. `names` is the stream's drone table, this
/// chunk's new names already appended; `first` is the index of the chunk's first point. Ids
/// are trimmed, as the track files' are: an id of spaces is no id.
fn chunk_points<'a>(
    chunk: &'a pb::TrackChunk,
    names: &'a [String],
    first: usize,
) -> Result<Vec<Pt<'a>>, Status> {
    let mut out: Vec<Pt<'a>> = chunk
        .points
        .iter()
        .map(|p| Pt {
            t: p.t,
            id: p.id.trim(),
            x: p.x,
            y: p.y,
            z: p.z,
        })
        .collect();
    if let Some(c) = &chunk.columns {
        let n = c.t.len();
        if c.x.len() != n
            || c.y.len() != n
            || c.z.len() != n
            || !(c.drone.is_empty() || c.drone.len() == n)
        {
            return Err(invalid(format!(
                "point {}: columns of unequal length (t {}, x {}, y {}, z {}, drone {})",
                first + out.len(),
                n,
                c.x.len(),
                c.y.len(),
                c.z.len(),
                c.drone.len()
            )));
        }
        out.reserve(n);
        for i in 0..n {
            let id = match c.drone.get(i) {
                None => "",
                Some(&d) => names.get(d as usize).map(|n| n.trim()).ok_or_else(|| {
                    invalid(format!(
                        "point {}: drone index {d} names no drone (the stream has {})",
                        first + out.len(),
                        names.len()
                    ))
                })?,
            };
            out.push(Pt {
                t: c.t[i],
                id,
                x: c.x[i],
                y: c.y[i],
                z: c.z[i],
            });
        }
    }
    Ok(out)
}

/// Checks one point of a stream; `labeled` is fixed by the first point.
fn check_point(index: usize, p: Pt<'_>, labeled: &mut Option<bool>) -> Result<(), Status> {
    for (name, v) in [("t", p.t), ("x", p.x), ("y", p.y), ("z", p.z)] {
        if !v.is_finite() {
            return Err(invalid(format!(
                "point {index}: {name} is {v}, not a finite number"
            )));
        }
    }
    let has_id = !p.id.is_empty();
    match labeled {
        None => *labeled = Some(has_id),
        Some(l) if *l != has_id => {
            return Err(invalid(format!(
                "point {index}: {} while earlier points {}",
                if has_id { "has an id" } else { "has no id" },
                if *l { "have ids" } else { "have none" }
            )));
        }
        _ => {}
    }
    if p.id.chars().any(char::is_control) {
        return Err(invalid(format!(
            "point {index}: id holds a control character"
        )));
    }
    Ok(())
}

/// The rows of a track stream as CSV `t,id,x,y,z`, checked as they arrive: numbers finite,
/// ids all present or all absent, no drone twice at the same time. Numbers are written in their
/// shortest form that reads back to the same `f64`, so the recording holds exactly the points
/// sent.
struct CsvRecording {
    csv: RowWriter,
    points: usize,
    labeled: Option<bool>,
    drones: std::collections::HashMap<String, usize>,
    /// Per drone: its times with their point index, and whether they came in increasing order
    /// (then no two can be equal; otherwise they are checked at the end).
    times: Vec<(Vec<(f64, usize)>, bool)>,
}

impl Default for CsvRecording {
    fn default() -> CsvRecording {
        CsvRecording {
            csv: RowWriter::new(TrackFormat::Csv, true),
            points: 0,
            labeled: None,
            drones: std::collections::HashMap::new(),
            times: Vec::new(),
        }
    }
}

impl CsvRecording {
    fn push(&mut self, p: Pt<'_>) -> Result<(), Status> {
        let index = self.points;
        check_point(index, p, &mut self.labeled)?;
        if !p.id.is_empty() {
            let drone = match self.drones.get(p.id) {
                Some(&d) => d,
                None => {
                    self.drones.insert(p.id.to_string(), self.times.len());
                    self.times.push((Vec::new(), true));
                    self.times.len() - 1
                }
            };
            let (times, increasing) = &mut self.times[drone];
            if times.last().is_some_and(|&(last, _)| last >= p.t) {
                *increasing = false;
            }
            times.push((p.t, index));
        }
        self.csv.row(p.t, p.id, [p.x, p.y, p.z]);
        self.points += 1;
        Ok(())
    }

    /// Refuses a drone seen twice at the same time, naming the later point.
    fn check_times(&mut self) -> Result<(), Status> {
        for (id, &drone) in &self.drones {
            let (times, increasing) = &mut self.times[drone];
            if *increasing {
                continue;
            }
            times.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            if let Some(w) = times.windows(2).find(|w| w[0].0 == w[1].0) {
                return Err(invalid(format!(
                    "point {}: drone {id} is already at t = {} (point {})",
                    w[1].1, w[1].0, w[0].1
                )));
            }
        }
        Ok(())
    }
}

/// A SubmitTracks stream as it arrives, chunk by chunk: every point checked, the recording
/// written as CSV. What [`ChunkIngest::finish`] returns parses back to the same points.
#[derive(Default)]
pub struct ChunkIngest {
    recording: CsvRecording,
    names: Vec<String>,
    chunks: usize,
}

impl ChunkIngest {
    /// Takes the next chunk: its points checked and recorded.
    ///
    /// # Errors
    /// `INVALID_ARGUMENT` naming the chunk or the point that is wrong.
    pub fn take(&mut self, chunk: &pb::TrackChunk) -> Result<(), Status> {
        if self.chunks > 0 {
            first_chunk_only(chunk, self.chunks)?;
        }
        self.chunks += 1;
        if let Some(c) = &chunk.columns {
            self.names.extend(c.drone_names.iter().cloned());
        }
        for p in chunk_points(chunk, &self.names, self.recording.points)? {
            self.recording.push(p)?;
        }
        Ok(())
    }

    /// The recording, CSV `t,id,x,y,z`.
    ///
    /// # Errors
    /// `INVALID_ARGUMENT` for a stream without points, or a drone twice at one time.
    pub fn finish(mut self) -> Result<Vec<u8>, Status> {
        if self.recording.points == 0 {
            return Err(invalid("the stream carried no points".to_string()));
        }
        self.recording.check_times()?;
        Ok(self.recording.csv.finish().into_bytes())
    }
}

fn first_chunk_only(chunk: &pb::TrackChunk, index: usize) -> Result<(), Status> {
    if !chunk.params.is_empty()
        || !chunk.request_id.is_empty()
        || chunk.window_s != 0.0
        || chunk.update_every_s != 0.0
    {
        return Err(invalid(format!(
            "chunk {index}: params, request_id, window_s and update_every_s belong to the first chunk"
        )));
    }
    Ok(())
}

fn params_value(params: &std::collections::HashMap<String, String>) -> Value {
    Value::Object(
        params
            .iter()
            .map(|(k, v)| (k.clone(), Value::String(v.clone())))
            .collect(),
    )
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

#[tonic::async_trait]
impl SwarmTopology for Grpc {
    async fn submit_tracks(
        &self,
        request: Request<Streaming<pb::TrackChunk>>,
    ) -> Result<Response<pb::Job>, Status> {
        self.authorize(&request, Access::Write)?;
        let limit = self.app.settings.max_upload_bytes;
        let mut stream = request.into_inner();
        let mut ingest = ChunkIngest::default();
        let mut checked = None;
        let mut request_id = None;
        // An error here (the client cut the stream off) returns before anything is stored.
        while let Some(chunk) = stream.message().await? {
            if ingest.chunks == 0 {
                checked = Some(check_submission(&params_value(&chunk.params), None)?);
                request_id = (!chunk.request_id.is_empty()).then(|| chunk.request_id.clone());
            }
            ingest.take(&chunk)?;
            if ingest.recording.csv.len() as u64 > limit {
                return Err(ApiError::TooLarge(limit).into());
            }
        }
        let csv = ingest.finish()?;
        let Some(checked) = checked else {
            return Err(invalid("the stream carried no points".to_string()));
        };
        // From here on the client has sent everything: store and queue in a task of its own,
        // which finishes even if the client goes away now, so that a recording is never left
        // without its job.
        let app = self.app.clone();
        let stored = tokio::spawn(async move {
            let upload = save_stream(
                futures_util::stream::iter([Ok::<_, Infallible>(Bytes::from(csv))]),
                &app.store.tmp_dir(),
                limit,
            )
            .await?;
            // Every row was checked on arrival: no need to parse the file back.
            let (recording, new) = keep_upload(&app.store, upload, Format::Csv).await?;
            let queued = queue_job(&app, &recording.id, checked, request_id).await;
            if queued.is_err() && new {
                let _ = app.store.delete_recording(&recording.id).await;
            }
            queued
        });
        let job = stored
            .await
            .map_err(|e| ApiError::Internal(format!("storing a streamed recording: {e}")))??;
        Ok(Response::new(job_to_pb(&job)))
    }

    async fn get_job(
        &self,
        request: Request<pb::GetJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        self.authorize(&request, Access::Read)?;
        let job = existing_job(&self.app, &request.get_ref().id).await?;
        Ok(Response::new(job_to_pb(&job)))
    }

    async fn list_jobs(
        &self,
        request: Request<pb::ListJobsRequest>,
    ) -> Result<Response<pb::ListJobsResponse>, Status> {
        self.authorize(&request, Access::Read)?;
        let r = request.into_inner();
        let some = |s: String| (!s.is_empty()).then_some(s);
        let page = list_page(
            &self.app,
            ListQuery {
                state: some(r.state),
                topology: some(r.topology),
                created_since: some(r.created_since),
                created_until: some(r.created_until),
                recording_id: None,
                page_size: (r.page_size != 0).then_some(i64::from(r.page_size)),
                page_token: some(r.page_token),
            },
        )
        .await?;
        Ok(Response::new(pb::ListJobsResponse {
            jobs: page.items.iter().map(job_to_pb).collect(),
            next_page_token: page.next_page_token.unwrap_or_default(),
        }))
    }

    async fn cancel_job(
        &self,
        request: Request<pb::CancelJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        self.authorize(&request, Access::Write)?;
        let id = &request.get_ref().id;
        let job = self
            .app
            .store
            .cancel(id)
            .await
            .map_err(ApiError::from)?
            .ok_or_else(|| ApiError::NotFound(format!("no job {id:?}")))?;
        if matches!(job.state, JobState::Succeeded | JobState::Failed) {
            return Err(
                ApiError::Conflict(format!("job {id} already {}", job.state.as_str())).into(),
            );
        }
        Ok(Response::new(job_to_pb(&job)))
    }

    type WatchJobStream = BoxStream<pb::Job>;

    async fn watch_job(
        &self,
        request: Request<pb::WatchJobRequest>,
    ) -> Result<Response<Self::WatchJobStream>, Status> {
        self.authorize(&request, Access::Read)?;
        let id = request.into_inner().id;
        // Subscribed before the first read, so no change falls between the two.
        let mut changes = self.app.store.subscribe();
        let first = existing_job(&self.app, &id).await?;
        let (tx, rx) = mpsc::channel(16);
        let store = self.app.store.clone();
        let mut shutdown = self.app.shutdown.clone();
        tokio::spawn(async move {
            let key = |j: &Job| (j.state, j.stage.clone(), j.progress.to_bits(), j.attempts);
            let mut last = key(&first);
            let mut done = first.state.is_final();
            if tx.send(Ok(job_to_pb(&first))).await.is_err() {
                return;
            }
            while !done {
                tokio::select! {
                    heard = changes.recv() => match heard {
                        Ok(changed) if changed != id && changed != ANY_JOB => continue,
                        Err(tokio::sync::broadcast::error::RecvError::Closed) => return,
                        _ => {}
                    },
                    // Changes made by another process on the same database are not heard.
                    _ = tokio::time::sleep(WATCH_POLL) => {}
                    _ = stopped(&mut shutdown) => {
                        let _ = tx.send(Err(Status::unavailable("the server is shutting down"))).await;
                        return;
                    }
                }
                let job = match store.job(&id).await {
                    Ok(Some(job)) => job,
                    Ok(None) => {
                        let _ = tx
                            .send(Err(Status::not_found(format!("job {id} was deleted"))))
                            .await;
                        return;
                    }
                    Err(e) => {
                        let _ = tx.send(Err(ApiError::from(e).into())).await;
                        return;
                    }
                };
                done = job.state.is_final();
                if key(&job) != last {
                    last = key(&job);
                    if tx.send(Ok(job_to_pb(&job))).await.is_err() {
                        return;
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn get_report(
        &self,
        request: Request<pb::GetReportRequest>,
    ) -> Result<Response<pb::Report>, Status> {
        self.authorize(&request, Access::Read)?;
        let (json, value) = self.report(&request.get_ref().id).await?;
        let mut report = report_from_value(&value);
        report.report_json = json + "\n";
        Ok(Response::new(report))
    }

    async fn list_turns(
        &self,
        request: Request<pb::ListTurnsRequest>,
    ) -> Result<Response<pb::ListTurnsResponse>, Status> {
        self.authorize(&request, Access::Read)?;
        let r = request.into_inner();
        finished_job(&self.app, &r.id).await?;
        let drone = (!r.drone.is_empty()).then_some(r.drone.as_str());
        let turns = self
            .app
            .store
            .turns(&r.id, drone)
            .await
            .map_err(ApiError::from)?;
        Ok(Response::new(pb::ListTurnsResponse {
            turns: turns
                .into_iter()
                .map(|t| pb::TurnEvent {
                    drone: t.drone,
                    t: t.t,
                    x: t.x,
                    y: t.y,
                    z: t.z,
                    angle_deg: t.angle_deg,
                })
                .collect(),
        }))
    }

    async fn get_graph(
        &self,
        request: Request<pb::GetGraphRequest>,
    ) -> Result<Response<pb::Graph>, Status> {
        self.authorize(&request, Access::Read)?;
        let (_, value) = self.report(&request.get_ref().id).await?;
        Ok(Response::new(graph_from_value(&value)))
    }

    type LiveAnalyzeStream = BoxStream<pb::LiveUpdate>;

    async fn live_analyze(
        &self,
        request: Request<Streaming<pb::TrackChunk>>,
    ) -> Result<Response<Self::LiveAnalyzeStream>, Status> {
        self.authorize(&request, Access::Write)?;
        let permit = self.live.clone().try_acquire_owned().map_err(|_| {
            Status::resource_exhausted(format!(
                "{} LiveAnalyze streams are open, the most this server runs at once",
                self.max_live_streams
            ))
        })?;
        let stream = request.into_inner();
        let (tx, rx) = mpsc::channel(16);
        let budget = self.app.settings.memory_budget_bytes;
        let timeout = self.app.settings.job_timeout;
        tokio::spawn(async move {
            let _permit = permit;
            if let Err(status) = live_session(stream, &tx, budget, timeout).await {
                let _ = tx.send(Err(status)).await;
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

impl Grpc {
    /// The stored report of a succeeded job, as text and parsed.
    async fn report(&self, id: &str) -> Result<(String, Value), Status> {
        finished_job(&self.app, id).await?;
        let json = self
            .app
            .store
            .report(id)
            .await
            .map_err(ApiError::from)?
            .ok_or_else(|| ApiError::Internal(format!("job {id} succeeded without a report")))?;
        let value = serde_json::from_str(&json)
            .map_err(|e| ApiError::Internal(format!("report of {id}: {e}")))?;
        Ok((json, value))
    }
}

/// The points of a LiveAnalyze stream within the window, per drone in time order.
struct LiveWindow {
    tracks: BTreeMap<String, Vec<Point>>,
    held: usize,
    newest_s: f64,
    first_s: Option<f64>,
    last_update_s: Option<f64>,
    last_turn_s: f64,
    window_s: f64,
    every_s: f64,
    params: Params,
    since_update: usize,
}

impl LiveWindow {
    fn push(&mut self, id: &str, p: Point) {
        if p.t < self.newest_s - self.window_s {
            return; // older than the window: it could change nothing any more
        }
        self.newest_s = self.newest_s.max(p.t);
        self.first_s.get_or_insert(p.t);
        let track = self.tracks.entry(id.to_string()).or_default();
        match track.last() {
            Some(last) if last.t < p.t => track.push(p),
            None => track.push(p),
            Some(_) => match track.binary_search_by(|q| q.t.total_cmp(&p.t)) {
                Ok(i) => track[i] = p,
                Err(i) => track.insert(i, p),
            },
        }
        self.held += 1;
        self.since_update += 1;
    }

    fn due(&self) -> bool {
        let from = self.last_update_s.or(self.first_s).unwrap_or(self.newest_s);
        self.newest_s - from >= self.every_s
    }

    /// Drops what fell out of the window and returns a copy of the rest as tracks.
    fn snapshot(&mut self) -> Tracks {
        let start = self.newest_s - self.window_s;
        self.held = 0;
        let mut tracks = Vec::new();
        self.tracks.retain(|id, points| {
            let keep_from = points.partition_point(|p| p.t < start);
            points.drain(..keep_from);
            if points.is_empty() {
                return false;
            }
            tracks.push(Track {
                id: id.clone(),
                points: points.clone(),
            });
            true
        });
        self.held = self.tracks.values().map(Vec::len).sum();
        tracks.sort_by(|a, b| cmp_labels(&a.id, &b.id));
        Tracks { tracks }
    }

    /// Analyses the window; `None` when it holds nothing to analyse. The analysis stops within
    /// a second when the client goes away (`tx` closes) or it runs past `timeout`.
    async fn update(
        &mut self,
        tx: &mpsc::Sender<Result<pb::LiveUpdate, Status>>,
        timeout: Option<Duration>,
    ) -> Result<Option<pb::LiveUpdate>, Status> {
        let tracks = self.snapshot();
        self.last_update_s = Some(self.newest_s);
        self.since_update = 0;
        let params = self.params.clone();
        let cancel = Arc::new(AtomicBool::new(false));
        let mut work = tokio::task::spawn_blocking({
            let cancel = cancel.clone();
            move || analyze(&tracks, &params, &mut |_, _| {}, &cancel)
        });
        let deadline = timeout.map(|t| tokio::time::Instant::now() + t);
        let stopped = tokio::select! {
            done = &mut work => {
                Ok(done.map_err(|e| ApiError::Internal(format!("live analysis: {e}")))?)
            }
            _ = tx.closed() => Err(Status::cancelled("the client went away")),
            _ = crate::worker::sleep_until(deadline) => Err(Status::deadline_exceeded(format!(
                "a LiveAnalyze update ran past the job timeout of {} s (--job-timeout-secs); \
                 shorten window_s or lower the smoothing",
                timeout.unwrap_or_default().as_secs_f64()
            ))),
        };
        let report = match stopped {
            Ok(report) => report,
            Err(status) => {
                cancel.store(true, std::sync::atomic::Ordering::Relaxed);
                let _ = work.await;
                return Err(status);
            }
        };
        let report = match report {
            Ok(r) => r,
            Err(AnalysisError::OverBudget(m)) => return Err(Status::resource_exhausted(m)),
            Err(_) => return Ok(None),
        };
        let value = serde_json::to_value(&report)
            .map_err(|e| ApiError::Internal(format!("live report: {e}")))?;
        let new_turns: Vec<pb::TurnEvent> = report
            .turns
            .iter()
            .filter(|t| t.t > self.last_turn_s)
            .map(|t| pb::TurnEvent {
                drone: t.drone.clone(),
                t: t.t,
                x: t.x,
                y: t.y,
                z: t.z,
                angle_deg: t.angle_deg,
            })
            .collect();
        if let Some(last) = new_turns.iter().map(|t| t.t).reduce(f64::max) {
            self.last_turn_s = last;
        }
        Ok(Some(pb::LiveUpdate {
            swarm_time_s: self.newest_s,
            window_start_s: (self.newest_s - self.window_s).max(self.first_s.unwrap_or(0.0)),
            window_end_s: self.newest_s,
            new_turns,
            graph: Some(graph_from_value(&value)),
            verdict: Some(verdict_from_value(&value["verdict"])),
            points_held: self.held as u64,
        }))
    }
}

async fn live_session(
    mut stream: Streaming<pb::TrackChunk>,
    tx: &mpsc::Sender<Result<pb::LiveUpdate, Status>>,
    memory_budget_bytes: u64,
    timeout: Option<Duration>,
) -> Result<(), Status> {
    let mut window: Option<LiveWindow> = None;
    let mut names: Vec<String> = Vec::new();
    let (mut chunks, mut index) = (0usize, 0usize);
    while let Some(chunk) = stream.message().await? {
        let w = match window.as_mut() {
            Some(w) => {
                first_chunk_only(&chunk, chunks)?;
                w
            }
            None => {
                let params = swarmtopo_pipeline::Params {
                    memory_budget_bytes,
                    ..params_from_json(&params_value(&chunk.params)).map_err(invalid)?
                };
                let window_s = if chunk.window_s == 0.0 {
                    LIVE_WINDOW_S
                } else {
                    chunk.window_s
                };
                let every_s = if chunk.update_every_s == 0.0 {
                    LIVE_EVERY_S
                } else {
                    chunk.update_every_s
                };
                if !(10.0..=3600.0).contains(&window_s) {
                    return Err(invalid(format!(
                        "window_s: {window_s} is not between 10 and 3600"
                    )));
                }
                if !(every_s > 0.0 && every_s <= window_s) {
                    return Err(invalid(format!(
                        "update_every_s: {every_s} is not above 0 and at most window_s"
                    )));
                }
                window.insert(LiveWindow {
                    tracks: BTreeMap::new(),
                    held: 0,
                    newest_s: f64::NEG_INFINITY,
                    first_s: None,
                    last_update_s: None,
                    last_turn_s: f64::NEG_INFINITY,
                    window_s,
                    every_s,
                    params,
                    since_update: 0,
                })
            }
        };
        chunks += 1;
        let mut labeled = Some(true);
        if let Some(c) = &chunk.columns {
            names.extend(c.drone_names.iter().cloned());
        }
        for p in chunk_points(&chunk, &names, index)? {
            check_point(index, p, &mut labeled)
                .map_err(|s| invalid(format!("{} (LiveAnalyze needs drone ids)", s.message())))?;
            w.push(
                p.id,
                Point {
                    t: p.t,
                    x: p.x,
                    y: p.y,
                    z: p.z,
                },
            );
            index += 1;
            if w.held > MAX_LIVE_POINTS {
                return Err(Status::resource_exhausted(format!(
                    "the window holds more than {MAX_LIVE_POINTS} points; shorten window_s"
                )));
            }
            if w.due()
                && let Some(update) = w.update(tx, timeout).await?
                && tx.send(Ok(update)).await.is_err()
            {
                return Ok(()); // the client went away
            }
        }
    }
    if let Some(w) = window.as_mut().filter(|w| w.since_update > 0)
        && let Some(update) = w.update(tx, timeout).await?
    {
        let _ = tx.send(Ok(update)).await;
    }
    Ok(())
}

fn rfc(v: &Option<String>) -> String {
    v.clone().unwrap_or_default()
}

/// A job as the AIP-151 operation of the proto.
pub fn job_to_pb(job: &Job) -> pb::Job {
    let state = match job.state {
        JobState::Queued => pb::JobState::Queued,
        JobState::Running => pb::JobState::Running,
        JobState::Succeeded => pb::JobState::Succeeded,
        JobState::Failed => pb::JobState::Failed,
        JobState::Cancelled => pb::JobState::Cancelled,
    };
    let result = match job.state {
        JobState::Succeeded => job
            .verdict
            .as_ref()
            .map(|v| pb::job::Result::Verdict(verdict_from_value(v))),
        JobState::Failed | JobState::Cancelled => Some(pb::job::Result::Error(pb::JobError {
            code: if job.state == JobState::Cancelled {
                tonic::Code::Cancelled as i32
            } else {
                tonic::Code::Aborted as i32
            },
            message: job.error.clone().unwrap_or_default(),
        })),
        _ => None,
    };
    pb::Job {
        id: job.id.clone(),
        recording_id: job.recording_id.clone(),
        metadata: Some(pb::JobMetadata {
            state: state as i32,
            stage: job.stage.clone().unwrap_or_default(),
            progress: job.progress,
            attempts: job.attempts,
            created_at: job.created_at.clone(),
            started_at: rfc(&job.started_at),
            finished_at: rfc(&job.finished_at),
        }),
        done: job.state.is_final(),
        result,
        params: job
            .params
            .as_object()
            .into_iter()
            .flatten()
            .map(|(k, v)| {
                let text = v.as_str().map_or_else(|| v.to_string(), str::to_string);
                (k.clone(), text)
            })
            .collect(),
    }
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(0.0)
}

fn count(v: &Value) -> u64 {
    v.as_u64().unwrap_or(0)
}

fn text(v: &Value) -> String {
    v.as_str().unwrap_or_default().to_string()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array().into_iter().flatten().map(text).collect()
}

fn verdict_from_value(v: &Value) -> pb::Verdict {
    pb::Verdict {
        topology: text(&v["topology"]),
        confidence: num(&v["confidence"]),
        scores: v["scores"]
            .as_object()
            .into_iter()
            .flatten()
            .map(|(k, s)| (k.clone(), num(s)))
            .collect(),
    }
}

fn graph_from_value(report: &Value) -> pb::Graph {
    let g = &report["graph"];
    let m = &g["metrics"];
    let most = &m["most_critical"];
    pb::Graph {
        nodes: strings(&g["nodes"]),
        edges: g["edges"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|e| pb::GraphEdge {
                source: text(&e["source"]),
                target: text(&e["target"]),
                weight: num(&e["weight"]),
                support: count(&e["support"]),
                lag_s: num(&e["lag_s"]),
            })
            .collect(),
        metrics: Some(pb::GraphMetrics {
            density: num(&m["density"]),
            clustering: num(&m["clustering"]),
            degree: m["degree"]
                .as_object()
                .into_iter()
                .flatten()
                .map(|(k, d)| (k.clone(), count(d)))
                .collect(),
            betweenness: m["betweenness"]
                .as_object()
                .into_iter()
                .flatten()
                .map(|(k, b)| (k.clone(), num(b)))
                .collect(),
            critical: strings(&m["critical"]),
            most_critical: text(&most[0]),
            most_critical_cuts: count(&most[1]),
        }),
        roles: report["roles"]
            .as_object()
            .into_iter()
            .flatten()
            .map(|(k, r)| (k.clone(), text(r)))
            .collect(),
    }
}

fn score_from_value(v: &Value) -> pb::Score {
    pb::Score {
        tp: count(&v["tp"]),
        fp: count(&v["fp"]),
        r#fn: count(&v["fn"]),
        tn: count(&v["tn"]),
        precision: num(&v["precision"]),
        recall: num(&v["recall"]),
        accuracy: num(&v["accuracy"]),
        f1: num(&v["f1"]),
    }
}

/// The proto report of a version-1 report document.
pub fn report_from_value(r: &Value) -> pb::Report {
    let i = &r["input"];
    let p = &r["pattern"];
    let d = &r["delay"];
    let e = &r["evaluation"];
    pb::Report {
        schema: text(&r["schema"]),
        input: Some(pb::InputSummary {
            kind: text(&i["kind"]),
            drones: count(&i["drones"]),
            duration_s: num(&i["duration_s"]),
            points: count(&i["points"]),
        }),
        turns: r["turns"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|t| pb::TurnEvent {
                drone: text(&t["drone"]),
                t: num(&t["t"]),
                x: num(&t["x"]),
                y: num(&t["y"]),
                z: num(&t["z"]),
                angle_deg: num(&t["angle_deg"]),
            })
            .collect(),
        graph: Some(graph_from_value(r)),
        verdict: Some(verdict_from_value(&r["verdict"])),
        pattern: Some(pb::Pattern {
            signature: p["signature"]
                .as_array()
                .into_iter()
                .flatten()
                .map(count)
                .collect(),
            share: num(&p["share"]),
            episodes: count(&p["episodes"]),
        }),
        segments: r["segments"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|s| pb::Segment {
                start_s: num(&s["start_s"]),
                end_s: num(&s["end_s"]),
                topology: text(&s["topology"]),
                confidence: num(&s["confidence"]),
                edges: s["edges"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(|l| pb::Link {
                        a: text(&l[0]),
                        b: text(&l[1]),
                    })
                    .collect(),
            })
            .collect(),
        delay: Some(pb::DelayEstimate {
            mean_s: num(&d["mean_s"]),
            sd_s: num(&d["sd_s"]),
            min_s: num(&d["min_s"]),
            max_s: num(&d["max_s"]),
        }),
        notes: strings(&r["notes"]),
        evaluation: (!e.is_null()).then(|| pb::Evaluation {
            turns: Some(score_from_value(&e["turns"])),
            edges: Some(score_from_value(&e["edges"])),
            truth_topology: text(&e["truth_topology"]),
            verdict_correct: e["verdict_correct"].as_bool().unwrap_or(false),
            segment_edges: (!e["segments"].is_null())
                .then(|| score_from_value(&e["segments"]["edges"])),
            segment_agreement: num(&e["segments"]["agreement"]),
            has_segments: !e["segments"].is_null(),
            tracking: e["tracking"].as_object().map(|t| {
                let count = |k: &str| t.get(k).and_then(serde_json::Value::as_u64).unwrap_or(0);
                let real = |k: &str| t.get(k).and_then(serde_json::Value::as_f64).unwrap_or(0.0);
                pb::TrackingScore {
                    rmse_m: real("rmse_m"),
                    id_switches: count("id_switches"),
                    mota: real("mota"),
                    idf1: real("idf1"),
                    fragmentation: real("fragmentation"),
                    matched: count("matched"),
                    truth_points: count("truth_points"),
                    tracked_points: count("tracked_points"),
                }
            }),
        }),
        report_json: String::new(),
    }
}
