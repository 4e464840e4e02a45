//! `swarmtopo stream FILE --server URL`: the gRPC client. Submits a track file by streaming it
//! and follows the job to its verdict, or (`--live`) analyses it live and prints each update.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context as _, bail};
use clap::Args;
use swarmtopo_pipeline::tracks::{ParseLimits, parse_tracks};
use swarmtopo_pipeline::{Params, TrackInput};
use tonic::metadata::MetadataValue;
use tonic::transport::Channel;

use crate::grpc::pb;
use crate::grpc::pb::swarm_topology_client::SwarmTopologyClient;

/// Points per message sent.
const CHUNK_POINTS: usize = 20_000;

/// Settings of `swarmtopo stream`.
#[derive(Debug, Clone, Args)]
pub struct StreamArgs {
    /// Track file (CSV or NDJSON, with or without ids; --live needs ids).
    pub input: PathBuf,
    /// The server (`swarmtopo serve`), gRPC and REST on one port.
    #[arg(
        long,
        env = "SWARMTOPO_SERVER",
        default_value = "http://127.0.0.1:8080"
    )]
    pub server: String,
    /// Analyse live over a sliding window instead of submitting a job.
    #[arg(long)]
    pub live: bool,
    /// Print the final report (version 1, as `swarmtopo analyze --json`) instead of a summary;
    /// with --live, one JSON object per update.
    #[arg(long)]
    pub json: bool,
    /// Set an analysis parameter, e.g. --param tau=0.6 (repeatable).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// Bearer token (the write token when the server has one).
    #[arg(long, env = "SWARMTOPO_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Makes a retried submission return the first job.
    #[arg(long)]
    pub request_id: Option<String>,
    /// --live: window length, seconds of swarm time.
    #[arg(long, default_value_t = 120.0)]
    pub window_s: f64,
    /// --live: seconds of swarm time between updates.
    #[arg(long, default_value_t = 10.0)]
    pub update_every_s: f64,
}

/// Adds `authorization: Bearer <token>` to every call, when there is a token.
#[derive(Debug, Clone, Default)]
pub struct BearerToken(Option<MetadataValue<tonic::metadata::Ascii>>);

impl BearerToken {
    /// The interceptor for `token`.
    ///
    /// # Errors
    /// A token with characters a header cannot carry.
    pub fn new(token: Option<&str>) -> anyhow::Result<BearerToken> {
        Ok(BearerToken(match token {
            Some(t) => Some(
                format!("Bearer {t}")
                    .parse()
                    .context("the token holds characters a header cannot")?,
            ),
            None => None,
        }))
    }
}

impl tonic::service::Interceptor for BearerToken {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(t) = &self.0 {
            request.metadata_mut().insert("authorization", t.clone());
        }
        Ok(request)
    }
}

/// The generated client with a bearer token.
pub type Client =
    SwarmTopologyClient<tonic::service::interceptor::InterceptedService<Channel, BearerToken>>;

/// The points of a parsed track stream as protobuf points, in time order (unlabeled points
/// get an empty id).
pub fn points_from_input(input: TrackInput) -> Vec<pb::TrackPoint> {
    let mut points: Vec<pb::TrackPoint> = match input {
        TrackInput::Labeled(tracks) => tracks
            .tracks
            .iter()
            .flat_map(|t| {
                t.points.iter().map(|p| pb::TrackPoint {
                    t: p.t,
                    id: t.id.clone(),
                    x: p.x,
                    y: p.y,
                    z: p.z,
                })
            })
            .collect(),
        TrackInput::Unlabeled(d) => d
            .points
            .iter()
            .map(|p| pb::TrackPoint {
                t: p.t,
                id: String::new(),
                x: p.x,
                y: p.y,
                z: p.z,
            })
            .collect(),
    };
    points.sort_by(|a, b| a.t.total_cmp(&b.t));
    points
}

/// The file's points as protobuf points, in time order.
fn points_of(args: &StreamArgs) -> anyhow::Result<Vec<pb::TrackPoint>> {
    let bytes =
        std::fs::read(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let input = parse_tracks(&bytes, ParseLimits::default())
        .with_context(|| args.input.display().to_string())?;
    Ok(points_from_input(input))
}

/// Points as stream messages of `per` points each, in columns: drone names go into the table
/// of the chunk where each first appears.
pub fn column_chunks(points: &[pb::TrackPoint], per: usize) -> Vec<pb::TrackChunk> {
    let mut index: std::collections::HashMap<&str, u32> = std::collections::HashMap::new();
    points
        .chunks(per.max(1))
        .map(|batch| {
            let mut c = pb::PointColumns::default();
            let labeled = batch.iter().any(|p| !p.id.is_empty());
            for p in batch {
                c.t.push(p.t);
                c.x.push(p.x);
                c.y.push(p.y);
                c.z.push(p.z);
                if labeled {
                    let next = index.len() as u32;
                    let d = *index.entry(p.id.as_str()).or_insert_with(|| {
                        c.drone_names.push(p.id.clone());
                        next
                    });
                    c.drone.push(d);
                }
            }
            pb::TrackChunk {
                columns: Some(c),
                ..pb::TrackChunk::default()
            }
        })
        .collect()
}

/// The points a stream message carries, as points and in columns.
pub fn points_in(chunk: &pb::TrackChunk) -> usize {
    chunk.points.len() + chunk.columns.as_ref().map_or(0, |c| c.t.len())
}

/// The points as stream messages; the first carries the settings.
fn chunks_of(
    args: &StreamArgs,
    points: Vec<pb::TrackPoint>,
) -> anyhow::Result<Vec<pb::TrackChunk>> {
    let mut check = Params::default();
    let mut params = std::collections::HashMap::new();
    for pair in &args.params {
        let (k, v) = pair
            .split_once('=')
            .with_context(|| format!("--param {pair:?}: give NAME=VALUE"))?;
        check.set(k, v)?;
        params.insert(k.to_string(), v.to_string());
    }
    let mut chunks = column_chunks(&points, CHUNK_POINTS);
    if chunks.is_empty() {
        chunks.push(pb::TrackChunk::default());
    }
    let first = &mut chunks[0];
    first.params = params;
    first.request_id = args.request_id.clone().unwrap_or_default();
    if args.live {
        first.window_s = args.window_s;
        first.update_every_s = args.update_every_s;
    }
    Ok(chunks)
}

async fn connect(args: &StreamArgs) -> anyhow::Result<Client> {
    let channel = Channel::from_shared(args.server.clone())
        .with_context(|| format!("--server {:?}", args.server))?
        .connect()
        .await
        .with_context(|| format!("connecting to {}", args.server))?;
    let interceptor = BearerToken::new(args.token.as_deref())?;
    Ok(SwarmTopologyClient::with_interceptor(channel, interceptor)
        .max_decoding_message_size(crate::grpc::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(crate::grpc::MAX_MESSAGE_BYTES))
}

fn state_name(job: &pb::Job) -> &'static str {
    let state = job.metadata.as_ref().map_or(0, |m| m.state);
    match pb::JobState::try_from(state) {
        Ok(pb::JobState::Queued) => "queued",
        Ok(pb::JobState::Running) => "running",
        Ok(pb::JobState::Succeeded) => "succeeded",
        Ok(pb::JobState::Failed) => "failed",
        Ok(pb::JobState::Cancelled) => "cancelled",
        _ => "unknown",
    }
}

async fn submit(
    args: &StreamArgs,
    mut client: Client,
    chunks: Vec<pb::TrackChunk>,
) -> anyhow::Result<()> {
    let points: usize = chunks.iter().map(points_in).sum();
    let started = Instant::now();
    let job = client
        .submit_tracks(tokio_stream::iter(chunks))
        .await
        .context("SubmitTracks")?
        .into_inner();
    eprintln!(
        "streamed {points} points in {:.2} s: job {} queued",
        started.elapsed().as_secs_f64(),
        job.id
    );
    let mut watch = client
        .watch_job(pb::WatchJobRequest { id: job.id.clone() })
        .await
        .context("WatchJob")?
        .into_inner();
    let mut last = job;
    while let Some(job) = watch.message().await.context("WatchJob")? {
        let m = job.metadata.clone().unwrap_or_default();
        eprintln!(
            "job {}: {} {} {:.0} %",
            job.id,
            state_name(&job),
            m.stage,
            100.0 * m.progress
        );
        last = job;
    }
    match state_name(&last) {
        "succeeded" => {}
        other => {
            let why = match &last.result {
                Some(pb::job::Result::Error(e)) => e.message.clone(),
                _ => String::new(),
            };
            bail!("job {} {other}: {why}", last.id);
        }
    }
    let report = client
        .get_report(pb::GetReportRequest {
            id: last.id.clone(),
        })
        .await
        .context("GetReport")?
        .into_inner();
    if args.json {
        print!("{}", report.report_json);
        return Ok(());
    }
    let v = report.verdict.unwrap_or_default();
    println!(
        "job {}: verdict {} (confidence {:.2})",
        last.id, v.topology, v.confidence
    );
    for e in report.graph.map(|g| g.edges).unwrap_or_default() {
        println!(
            "  {} -> {}  weight {:.2}  support {}  lag {:.2} s",
            e.source, e.target, e.weight, e.support, e.lag_s
        );
    }
    Ok(())
}

async fn live(
    args: &StreamArgs,
    mut client: Client,
    chunks: Vec<pb::TrackChunk>,
) -> anyhow::Result<()> {
    let mut updates = client
        .live_analyze(tokio_stream::iter(chunks))
        .await
        .context("LiveAnalyze")?
        .into_inner();
    while let Some(u) = updates.message().await.context("LiveAnalyze")? {
        let v = u.verdict.clone().unwrap_or_default();
        let edges: Vec<(String, String)> = u
            .graph
            .as_ref()
            .map(|g| {
                g.edges
                    .iter()
                    .map(|e| (e.source.clone(), e.target.clone()))
                    .collect()
            })
            .unwrap_or_default();
        if args.json {
            let line = serde_json::json!({
                "swarm_time_s": u.swarm_time_s,
                "window": [u.window_start_s, u.window_end_s],
                "new_turns": u.new_turns.len(),
                "points_held": u.points_held,
                "verdict": {"topology": v.topology, "confidence": v.confidence},
                "edges": edges,
            });
            println!("{line}");
        } else {
            println!(
                "t {:.1} s (window {:.1}-{:.1} s, {} points): {} ({:.2}), {} links, +{} turns",
                u.swarm_time_s,
                u.window_start_s,
                u.window_end_s,
                u.points_held,
                v.topology,
                v.confidence,
                edges.len(),
                u.new_turns.len()
            );
        }
    }
    Ok(())
}

/// Runs `swarmtopo stream`.
///
/// # Errors
/// A bad file or setting, an unreachable server, or a refused or failed job.
pub fn run(args: &StreamArgs) -> anyhow::Result<()> {
    let chunks = chunks_of(args, points_of(args)?)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async {
        let client = connect(args).await?;
        if args.live {
            live(args, client, chunks).await
        } else {
            submit(args, client, chunks).await
        }
    })
}
