//! The gRPC API against a real server on loopback (the REST port), with the generated client.

mod common;

use std::time::Duration;

use common::*;
use serde_json::{Value, json};
use swarmtopo::grpc::pb;
use swarmtopo::grpc::pb::swarm_topology_client::SwarmTopologyClient;
use swarmtopo::stream::{BearerToken, Client, column_chunks, points_from_input};
use swarmtopo_pipeline::tracks::{ParseLimits, parse_tracks};
use tempfile::TempDir;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;
use tonic::transport::Channel;

async fn client(server: &Server, token: Option<&str>) -> Client {
    let channel = Channel::from_shared(server.base.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    SwarmTopologyClient::with_interceptor(channel, BearerToken::new(token).unwrap())
        .max_encoding_message_size(64 << 20)
}

/// A client on a connection of its own, and a handle to its socket, to cut it.
async fn breakable_client(server: &Server) -> (Client, std::net::TcpStream) {
    let addr: std::net::SocketAddr = server.base.trim_start_matches("http://").parse().unwrap();
    let std_socket = std::net::TcpStream::connect(addr).unwrap();
    std_socket.set_nonblocking(true).unwrap();
    let handle = std_socket.try_clone().unwrap();
    let slot = std::sync::Arc::new(std::sync::Mutex::new(Some(std_socket)));
    let channel = tonic::transport::Endpoint::from_shared(server.base.clone())
        .unwrap()
        .connect_with_connector(tower::service_fn(move |_: tonic::transport::Uri| {
            let socket = slot.lock().unwrap().take();
            async move {
                let socket = socket.ok_or_else(|| std::io::Error::other("connected once"))?;
                Ok::<_, std::io::Error>(hyper_util::rt::TokioIo::new(
                    tokio::net::TcpStream::from_std(socket)?,
                ))
            }
        }))
        .await
        .unwrap();
    (
        SwarmTopologyClient::with_interceptor(channel, BearerToken::default()),
        handle,
    )
}

/// The points of a track file, in time order.
fn points(path: &std::path::Path) -> Vec<pb::TrackPoint> {
    points_from_input(parse_tracks(&std::fs::read(path).unwrap(), ParseLimits::default()).unwrap())
}

fn chunks(points: &[pb::TrackPoint], per: usize) -> Vec<pb::TrackChunk> {
    points
        .chunks(per)
        .map(|c| pb::TrackChunk {
            points: c.to_vec(),
            ..Default::default()
        })
        .collect()
}

fn state(job: &pb::Job) -> pb::JobState {
    pb::JobState::try_from(job.metadata.as_ref().unwrap().state).unwrap()
}

async fn nothing_stored(server: &Server) {
    let list = server.json("/v1/jobs").await;
    assert!(list["items"].as_array().unwrap().is_empty(), "{list}");
    assert_eq!(files_in(&server.data.join("recordings")), 0);
    assert_eq!(files_in(&server.data.join("tmp")), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_streamed_swarm_gives_the_report_analyze_gives() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--topology", "star", "--seed", "5"]);
    let server = Server::start(&dir.path().join("data"), &["--workers", "1"]).await;
    let mut c = client(&server, None).await;
    let mut stream = chunks(&points(&tracks), 5000);
    stream[0].params.insert("tau".into(), "0.5".into());
    stream[0].request_id = "grpc-1".into();
    let job = c
        .submit_tracks(tokio_stream::iter(stream.clone()))
        .await
        .unwrap()
        .into_inner();
    assert!(!job.done);
    assert_eq!(job.params["tau"], "0.5");
    let again = c
        .submit_tracks(tokio_stream::iter(stream))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        again.id, job.id,
        "the request id makes a retry return the first job"
    );
    // The same points as columns make the same recording, byte for byte.
    let mut columns = column_chunks(&points(&tracks), 3000);
    columns[0].params.insert("tau".into(), "0.5".into());
    let by_columns = c
        .submit_tracks(tokio_stream::iter(columns))
        .await
        .unwrap()
        .into_inner();
    assert_ne!(by_columns.id, job.id);
    assert_eq!(by_columns.recording_id, job.recording_id);

    let mut watch = c
        .watch_job(pb::WatchJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    let mut last = None;
    while let Some(j) = watch.message().await.unwrap() {
        last = Some(j);
    }
    let last = last.unwrap();
    assert!(last.done);
    assert_eq!(state(&last), pb::JobState::Succeeded);
    let Some(pb::job::Result::Verdict(verdict)) = &last.result else {
        panic!("{last:?}")
    };

    let report = c
        .get_report(pb::GetReportRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(report.report_json, cli_report(&tracks, &["tau=0.5"]).await);
    let doc: Value = serde_json::from_str(&report.report_json).unwrap();
    assert_eq!(report.verdict.as_ref().unwrap(), verdict);
    assert_eq!(
        verdict.topology,
        doc["verdict"]["topology"].as_str().unwrap()
    );
    assert_eq!(report.turns.len(), doc["turns"].as_array().unwrap().len());
    assert_eq!(
        report.input.as_ref().unwrap().points,
        doc["input"]["points"].as_u64().unwrap()
    );
    assert_eq!(
        report.segments.len(),
        doc["segments"].as_array().unwrap().len()
    );
    assert!(report.evaluation.is_none());
    let edges: Vec<(String, String)> = doc["graph"]["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["source"].as_str().unwrap().to_string(),
                e["target"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let graph = c
        .get_graph(pb::GetGraphRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    let got: Vec<(String, String)> = graph
        .edges
        .iter()
        .map(|e| (e.source.clone(), e.target.clone()))
        .collect();
    assert_eq!(got, edges);
    assert_eq!(graph.roles.len(), doc["roles"].as_object().unwrap().len());
    let turns = c
        .list_turns(pb::ListTurnsRequest {
            id: job.id.clone(),
            drone: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(turns.turns.len(), report.turns.len());
    let listed = c
        .list_jobs(pb::ListJobsRequest::default())
        .await
        .unwrap()
        .into_inner();
    assert_eq!(listed.jobs.len(), 2);
    assert_eq!(listed.jobs[1].id, job.id);
    let by_state = c
        .list_jobs(pb::ListJobsRequest {
            state: "queued".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(by_state.jobs.is_empty());

    // The CLI client prints the same report.
    let path = tracks.to_str().unwrap();
    let args = [
        "stream",
        path,
        "--server",
        &server.base,
        "--json",
        "--param",
        "tau=0.5",
    ];
    let (stdout, stderr) = swarmtopo_ok(&args).await;
    assert_eq!(stdout, report.report_json);
    assert!(stderr.contains("succeeded"));
    // Every point is counted, those sent in columns too.
    let sent = format!("streamed {} points", points(&tracks).len());
    assert!(stderr.contains(&sent), "{stderr}");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_job_sees_queued_running_succeeded() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60"]);
    let server = Server::start(&dir.path().join("data"), &["--workers", "1"]).await;
    let rec = server.upload_ok(&tracks).await;
    // A slow job keeps the only worker busy, so the next one is seen queued.
    let busy = server
        .submit_ok(json!({"recording_id": rec["id"], "params": slow_params(2.0)}))
        .await;
    server
        .wait_job(busy["id"].as_str().unwrap(), |j| j["state"] == "running")
        .await;
    let mut c = client(&server, None).await;
    let mut s = chunks(&points(&tracks), 4000);
    s[0].params.insert("smooth_ma_s".into(), "1".into());
    let job = c
        .submit_tracks(tokio_stream::iter(s))
        .await
        .unwrap()
        .into_inner();
    let mut watch = c
        .watch_job(pb::WatchJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    let mut seen = Vec::new();
    let mut progress = Vec::new();
    while let Some(j) = watch.message().await.unwrap() {
        let s = state(&j);
        if seen.last() != Some(&s) {
            seen.push(s);
        }
        progress.push(j.metadata.unwrap().progress);
    }
    assert_eq!(
        seen,
        vec![
            pb::JobState::Queued,
            pb::JobState::Running,
            pb::JobState::Succeeded
        ]
    );
    assert!(progress.windows(2).all(|w| w[0] <= w[1]), "{progress:?}");
    assert_eq!(progress.last(), Some(&1.0));
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_analysis_reports_a_ring_turning_into_a_mesh() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(
        dir.path(),
        &[
            "--topology",
            "ring",
            "--change-at",
            "200",
            "--change-to",
            "mesh",
            "--duration",
            "400",
        ],
    );
    let server = Server::start(&dir.path().join("data"), &["--workers", "0"]).await;
    let mut c = client(&server, None).await;
    let pts = points(&tracks);
    let mut s = chunks(&pts, 900);
    s[0].window_s = 120.0;
    s[0].update_every_s = 20.0;
    let mut updates = c
        .live_analyze(tokio_stream::iter(s))
        .await
        .unwrap()
        .into_inner();
    let mut all = Vec::new();
    while let Some(u) = updates.message().await.unwrap() {
        all.push(u);
    }
    let verdicts: Vec<(f64, String)> = all
        .iter()
        .map(|u| (u.swarm_time_s, u.verdict.clone().unwrap().topology))
        .collect();
    assert!(all.len() >= 18, "{verdicts:?}");
    // Windows of at least 80 s that end before the change see the ring; windows that start
    // after it see the mesh (shorter or straddling windows may see neither).
    let before: Vec<&String> = verdicts
        .iter()
        .filter(|(t, _)| (80.0..=200.0).contains(t))
        .map(|(_, v)| v)
        .collect();
    assert!(
        before.len() >= 6 && before.iter().all(|v| *v == "ring"),
        "{verdicts:?}"
    );
    let after: Vec<&pb::LiveUpdate> = all.iter().filter(|u| u.window_start_s >= 200.0).collect();
    let mesh = after
        .iter()
        .filter(|u| u.verdict.as_ref().unwrap().topology == "mesh")
        .count();
    assert!(after.len() >= 5 && 2 * mesh > after.len(), "{verdicts:?}");
    assert_eq!(verdicts.last().unwrap().1, "mesh", "{verdicts:?}");
    // Memory stays bounded: never more than the window's worth of points (9 drones at 10 Hz).
    let cap = 9 * 10 * 121;
    assert!(
        all.iter().all(|u| u.points_held as usize <= cap),
        "held more than the window"
    );
    assert!(
        all.iter()
            .all(|u| u.window_end_s - u.window_start_s <= 120.0 + 1e-9)
    );
    let turns: usize = all.iter().map(|u| u.new_turns.len()).sum();
    assert!(turns > 100, "{turns} turns reported");
    // Each turn is reported once: new turns come after the previous update's.
    let mut last = f64::NEG_INFINITY;
    for u in &all {
        for t in &u.new_turns {
            assert!(t.t > last);
        }
        if let Some(m) = u.new_turns.iter().map(|t| t.t).reduce(f64::max) {
            last = m;
        }
    }
    nothing_stored(&server).await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_aborted_and_oversized_streams_store_nothing() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let server = Server::start(&dir.path().join("data"), &["--workers", "1"]).await;
    let mut c = client(&server, None).await;
    let good = points(&tracks);
    let mut nan = good[..20].to_vec();
    nan[7].y = f64::NAN;
    let mut mixed = good[..20].to_vec();
    mixed[12].id.clear();
    let mut late_params = chunks(&good[..40], 10);
    late_params[2].params.insert("tau".into(), "0.5".into());
    let mut bad_param = chunks(&good[..40], 10);
    bad_param[0].params.insert("tau".into(), "9".into());
    let mut short_column = column_chunks(&good[..20], 10);
    short_column[1].columns.as_mut().unwrap().x.pop();
    let mut bad_index = column_chunks(&good[..20], 10);
    bad_index[1].columns.as_mut().unwrap().drone[3] = 42;
    let mut dup = good[..20].to_vec();
    dup[10] = dup[3].clone();
    let cases: Vec<(Vec<pb::TrackChunk>, &str)> = vec![
        (chunks(&nan, 5), "point 7: y is NaN"),
        (chunks(&mixed, 5), "point 12"),
        (late_params, "chunk 2"),
        (bad_param, "params.tau"),
        (Vec::new(), "no points"),
        (vec![pb::TrackChunk::default()], "no points"),
        (chunks(&dup, 5), "point 10: drone"),
        (short_column.clone(), "columns of unequal length"),
        (bad_index.clone(), "point 13: drone index 42"),
    ];
    for (stream, needle) in cases {
        let e = c
            .submit_tracks(tokio_stream::iter(stream))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{needle}: {e:?}");
        assert!(e.message().contains(needle), "{needle}: {}", e.message());
    }
    let e = c.live_analyze(tokio_stream::iter(chunks(&mixed, 5))).await;
    let e = match e {
        Err(e) => e,
        Ok(r) => r.into_inner().message().await.unwrap_err(),
    };
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("ids"), "{}", e.message());

    // A stream whose connection dies mid-way, without the stream being ended.
    let (mut cut, socket) = breakable_client(&server).await;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let call = tokio::spawn(async move { cut.submit_tracks(ReceiverStream::new(rx)).await });
    for chunk in chunks(&good, 500).into_iter().take(3) {
        tx.send(chunk).await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    socket.shutdown(std::net::Shutdown::Both).unwrap();
    assert!(call.await.unwrap().is_err());
    drop(tx);
    tokio::time::sleep(Duration::from_millis(300)).await;

    // A message over the limit.
    let many: Vec<pb::TrackPoint> = (0..450_000)
        .map(|i| pb::TrackPoint {
            t: i as f64 * 0.1,
            id: "1".into(),
            x: 1.0,
            y: 2.0,
            z: 3.0,
        })
        .collect();
    let e = c
        .submit_tracks(tokio_stream::iter(vec![pb::TrackChunk {
            points: many,
            ..Default::default()
        }]))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::OutOfRange, "{e:?}");
    assert!(e.message().contains("too large"), "{}", e.message());

    let e = c
        .get_job(pb::GetJobRequest {
            id: "job_nope".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    nothing_stored(&server).await;

    // A report before the job has succeeded.
    let rec = server.upload_ok(&tracks).await;
    let slow = server
        .submit_ok(json!({"recording_id": rec["id"], "params": slow_params(2.0)}))
        .await;
    let e = c
        .get_report(pb::GetReportRequest {
            id: slow["id"].as_str().unwrap().into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    let cancelled = c
        .cancel_job(pb::CancelJobRequest {
            id: slow["id"].as_str().unwrap().into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(matches!(
        state(&cancelled),
        pb::JobState::Running | pb::JobState::Cancelled
    ));
    server.stop().await;
}

/// A LiveAnalyze client that goes away while its window is being analysed frees its slot at
/// once: the analysis stops within a second instead of running to its end.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_stream_whose_client_leaves_stops_computing_and_frees_its_slot() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let server = Server::start(
        &dir.path().join("data"),
        &["--workers", "0", "--max-live-streams", "1"],
    )
    .await;
    let pts = points(&tracks);
    let mut first = chunks(&pts, 900);
    let params = minutes_params();
    for (name, value) in params.as_object().unwrap() {
        first[0].params.insert(name.clone(), value.to_string());
    }
    first[0].window_s = 30.0;
    first[0].update_every_s = 12.0;
    let (mut cut, socket) = breakable_client(&server).await;
    let (tx, rx) = tokio::sync::mpsc::channel(64);
    let call = tokio::spawn(async move { cut.live_analyze(ReceiverStream::new(rx)).await });
    // 9 drones × 14 s: the first update (12 s of the swarm at 1 kHz) is under way.
    for chunk in first.into_iter().take(14) {
        tx.send(chunk).await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut c = client(&server, None).await;
    let e = c
        .live_analyze(tokio_stream::iter(chunks(&pts[..10], 5)))
        .await;
    let e = match e {
        Err(e) => e,
        Ok(r) => r.into_inner().message().await.unwrap_err(),
    };
    assert_eq!(e.code(), Code::ResourceExhausted, "the one slot is taken");
    socket.shutdown(std::net::Shutdown::Both).unwrap();
    let _ = call.await;
    drop(tx);
    let gone = std::time::Instant::now();
    loop {
        let r = c
            .live_analyze(tokio_stream::iter(chunks(&pts[..10], 5)))
            .await;
        let refused = match r {
            Err(e) => e.code() == Code::ResourceExhausted,
            Ok(r) => {
                let mut r = r.into_inner();
                loop {
                    match r.message().await {
                        Ok(Some(_)) => {}
                        Ok(None) => break false,
                        Err(e) => break e.code() == Code::ResourceExhausted,
                    }
                }
            }
        };
        if !refused {
            break;
        }
        assert!(
            gone.elapsed() < Duration::from_secs(20),
            "the slot is still taken 20 s after the client left"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_health_and_reflection() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let server = Server::start_with_tokens(&dir.path().join("data")).await;
    let stream = || tokio_stream::iter(chunks(&points(&tracks), 1000));
    for token in [None, Some("r-secret"), Some("nope")] {
        let mut c = client(&server, token).await;
        let e = c.submit_tracks(stream()).await.unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated, "{token:?}");
        assert!(e.message().contains("write"));
    }
    assert_eq!(files_in(&server.data.join("recordings")), 0);
    assert_eq!(files_in(&server.data.join("tmp")), 0);
    let mut anon = client(&server, None).await;
    let e = anon
        .list_jobs(pb::ListJobsRequest::default())
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    let mut writer = client(&server, Some("w-secret")).await;
    let job = writer.submit_tracks(stream()).await.unwrap().into_inner();
    let mut reader = client(&server, Some("r-secret")).await;
    let got = reader
        .get_job(pb::GetJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(got.id, job.id);
    assert_eq!(state(&got), pb::JobState::Queued);

    let channel = Channel::from_shared(server.base.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let status = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "swarmtopo.v1.SwarmTopology".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        status.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    let mut reflection = ServerReflectionClient::new(channel);
    let request = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut answers = reflection
        .server_reflection_info(tokio_stream::iter(vec![request]))
        .await
        .unwrap()
        .into_inner();
    let answer = answers.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = answer.message_response else {
        panic!("{answer:?}")
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(
        names.contains(&"swarmtopo.v1.SwarmTopology".to_string()),
        "{names:?}"
    );

    // REST shares the port and the store: it sees the gRPC job.
    let r = server
        .http
        .get(server.url(&format!("/v1/jobs/{}", job.id)))
        .bearer_auth("r-secret")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), reqwest::StatusCode::OK);
    server.stop().await;
}
