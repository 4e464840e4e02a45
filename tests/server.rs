//! `swarmtopo serve`, black-box: a real server on 127.0.0.1 port 0 with a real SQLite file in a
//! temp dir, driven over HTTP. Most tests run the server in-process through `serve::run`; the
//! crash test runs the binary and kills it.

mod common;

use std::process::Command;

use common::*;
use reqwest::StatusCode;
use serde_json::{Value, json};
use swarmtopo::store::Store;
use tempfile::TempDir;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn upload_submit_poll_report_equals_the_cli() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--topology", "star", "--seed", "3"]);
    let server = Server::start(&dir.path().join("data"), &["--workers", "2"]).await;
    let rec = server.upload_ok(&tracks).await;
    assert_eq!(rec["kind"], "tracks");
    assert_eq!(rec["format"], "csv");
    assert_eq!(rec["bytes"], std::fs::metadata(&tracks).unwrap().len());
    let job = server
        .submit_ok(json!({"recording_id": rec["id"], "params": {"tau": 0.5}}))
        .await;
    assert_eq!(job["state"], "queued");
    assert_eq!(job["params"], json!({"tau": 0.5}));
    let id = job["id"].as_str().unwrap();
    let done = server.wait_job(id, is_final).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["progress"], 1.0);
    assert_eq!(done["attempts"], 1);
    assert!(done["started_at"].is_string() && done["finished_at"].is_string());

    let served = server.get(&format!("/v1/jobs/{id}/report")).await;
    assert_eq!(served.status(), StatusCode::OK);
    let served = served.text().await.unwrap();
    assert_eq!(served, cli_report(&tracks, &["tau=0.5"]).await);

    let report: Value = serde_json::from_str(&served).unwrap();
    assert_eq!(done["verdict"], report["verdict"]);
    let turns = server.json(&format!("/v1/jobs/{id}/turns")).await;
    let turns = turns["items"].as_array().unwrap();
    assert_eq!(turns.len(), report["turns"].as_array().unwrap().len());
    assert!(!turns.is_empty());
    for (a, b) in turns.iter().zip(report["turns"].as_array().unwrap()) {
        assert_eq!(a["drone"], b["drone"]);
        assert_eq!(a["t"], b["t"]);
    }
    let csv = server.get(&format!("/v1/jobs/{id}/turns?format=csv")).await;
    assert_eq!(csv.headers()["content-type"], "text/csv");
    assert_eq!(csv.text().await.unwrap().lines().count(), turns.len() + 1);
    let one = &turns[0]["drone"];
    let only = server
        .json(&format!(
            "/v1/jobs/{id}/turns?drone={}",
            one.as_str().unwrap()
        ))
        .await;
    assert!(
        only["items"]
            .as_array()
            .unwrap()
            .iter()
            .all(|t| t["drone"] == *one)
    );

    let graph = server.json(&format!("/v1/jobs/{id}/graph")).await;
    assert_eq!(graph["edges"], report["graph"]["edges"]);
    assert_eq!(graph["roles"], report["roles"]);
    let ng = server
        .json(&format!("/v1/jobs/{id}/graph?format=nodegraph"))
        .await;
    assert_eq!(
        ng["nodes"].as_array().unwrap().len(),
        report["graph"]["nodes"].as_array().unwrap().len()
    );
    assert_eq!(
        ng["edges"].as_array().unwrap().len(),
        report["graph"]["edges"].as_array().unwrap().len()
    );
    let e0 = &ng["edges"][0];
    assert_eq!(e0["source"], report["graph"]["edges"][0]["source"]);
    assert_eq!(e0["mainstat"], report["graph"]["edges"][0]["weight"]);

    let tracks_csv = server
        .get(&format!("/v1/jobs/{id}/tracks"))
        .await
        .text()
        .await
        .unwrap();
    assert_eq!(tracks_csv.lines().next(), Some("t,id,x,y,z"));
    assert_eq!(
        tracks_csv.lines().count() - 1,
        report["input"]["points"].as_u64().unwrap() as usize
    );

    let stats = server.json("/v1/stats?bucket=hour").await;
    assert_eq!(stats["jobs_by_state"]["succeeded"], 1);
    assert_eq!(stats["jobs_by_state"]["queued"], 0);
    let topology = report["verdict"]["topology"].as_str().unwrap();
    assert_eq!(stats["verdicts_by_topology"][topology], 1);
    assert_eq!(stats["over_time"].as_array().unwrap().len(), 1);
    let metrics = server.get("/metrics").await.text().await.unwrap();
    assert!(
        metrics.contains("swarmtopo_jobs{state=\"succeeded\"} 1"),
        "{metrics}"
    );
    assert!(metrics.contains("swarmtopo_job_runs_total{outcome=\"succeeded\"} 1"));
    assert!(metrics.contains("route=\"/v1/jobs/{id}\""));
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_same_bytes_are_one_recording() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let server = Server::start(&dir.path().join("data"), &["--workers", "0"]).await;
    let bytes = std::fs::read(&tracks).unwrap();
    let first = server.upload(bytes.clone(), "text/csv").await;
    assert_eq!(first.status(), StatusCode::CREATED);
    let location = first.headers()["location"].to_str().unwrap().to_string();
    let first: Value = first.json().await.unwrap();
    assert_eq!(
        location,
        format!("/v1/recordings/{}", first["id"].as_str().unwrap())
    );
    let again = server
        .upload(bytes.clone(), "application/octet-stream")
        .await;
    assert_eq!(again.status(), StatusCode::OK);
    assert_eq!(again.json::<Value>().await.unwrap(), first);
    let form = reqwest::multipart::Form::new().part(
        "file",
        reqwest::multipart::Part::bytes(bytes).file_name("tracks.csv"),
    );
    let multi = server
        .http
        .post(server.url("/v1/recordings"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(multi.status(), StatusCode::OK);
    assert_eq!(multi.json::<Value>().await.unwrap()["id"], first["id"]);
    assert_eq!(server.json(&location).await, first);
    assert_eq!(files_in(&server.data.join("recordings")), 1);
    assert_eq!(files_in(&server.data.join("tmp")), 0);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idempotency_key_returns_the_first_job() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let server = Server::start(&dir.path().join("data"), &["--workers", "0"]).await;
    let rec = server.upload_ok(&tracks).await;
    let body = json!({"recording_id": rec["id"], "params": {"tau": 0.6}});
    let first = server.submit(body.clone(), Some("retry-7")).await;
    assert_eq!(first.status(), StatusCode::ACCEPTED);
    let first: Value = first.json().await.unwrap();
    let again = server.submit(body.clone(), Some("retry-7")).await;
    assert_eq!(again.status(), StatusCode::ACCEPTED);
    assert_eq!(again.json::<Value>().await.unwrap()["id"], first["id"]);
    let other = server
        .submit(
            json!({"recording_id": rec["id"], "params": {"tau": 0.7}}),
            Some("retry-7"),
        )
        .await;
    assert_problem(other, StatusCode::UNPROCESSABLE_ENTITY, "retry-7").await;
    let unkeyed = server.submit_ok(body).await;
    assert_ne!(unkeyed["id"], first["id"]);
    let list = server.json("/v1/jobs").await;
    assert_eq!(list["items"].as_array().unwrap().len(), 2);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_stops_queued_jobs_at_once_and_running_ones_at_a_stage_boundary() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60"]);
    let data = dir.path().join("data");
    let server = Server::start(&data, &["--workers", "0"]).await;
    let rec = server.upload_ok(&tracks).await;
    let queued = server.submit_ok(json!({"recording_id": rec["id"]})).await;
    let id = queued["id"].as_str().unwrap();
    let r = server
        .http
        .post(server.url(&format!("/v1/jobs/{id}/cancel")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let cancelled: Value = r.json().await.unwrap();
    assert_eq!(cancelled["state"], "cancelled");
    assert_eq!(cancelled["attempts"], 0);
    assert_problem(
        server.get(&format!("/v1/jobs/{id}/report")).await,
        StatusCode::CONFLICT,
        "cancelled",
    )
    .await;
    server.stop().await;

    let server = Server::start(&data, &["--workers", "1"]).await;
    let slow = server
        .submit_ok(json!({"recording_id": rec["id"], "params": slow_params(3.0)}))
        .await;
    let id = slow["id"].as_str().unwrap();
    server.wait_job(id, |j| j["stage"] == "smooth").await;
    let r = server
        .http
        .post(server.url(&format!("/v1/jobs/{id}/cancel")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    assert_eq!(r.json::<Value>().await.unwrap()["state"], "running");
    let done = server.wait_job(id, is_final).await;
    assert_eq!(done["state"], "cancelled", "{done}");
    assert_eq!(
        done["stage"], "smooth",
        "stopped before the stage after smoothing"
    );
    // Beside the running server, the store opens only as it is (the data dir is locked).
    assert!(
        Store::open(&data).await.is_err(),
        "a second server on one data dir"
    );
    let rows = Store::open_existing(&data)
        .await
        .unwrap()
        .result_rows(id)
        .await
        .unwrap();
    assert!(rows.values().all(|n| *n == 0), "{rows:?}");
    let finished = server
        .http
        .post(server.url(&format!("/v1/jobs/{id}/cancel")))
        .send()
        .await
        .unwrap();
    assert_eq!(
        finished.status(),
        StatusCode::OK,
        "cancelling a cancelled job changes nothing"
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_puts_a_running_job_back_and_the_next_start_finishes_it() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60"]);
    let data = dir.path().join("data");
    let server = Server::start(&data, &["--workers", "1", "--shutdown-grace-secs", "0"]).await;
    let rec = server.upload_ok(&tracks).await;
    let job = server
        .submit_ok(json!({"recording_id": rec["id"], "params": slow_params(2.0)}))
        .await;
    let id = job["id"].as_str().unwrap().to_string();
    server.wait_job(&id, |j| j["stage"] == "smooth").await;
    server.stop().await;
    let store = Store::open_existing(&data).await.unwrap();
    let back = store.job(&id).await.unwrap().unwrap();
    assert_eq!(back.state.as_str(), "queued");
    assert_eq!(
        back.attempts, 0,
        "an attempt stopped by shutdown is not counted"
    );
    store.close().await;

    let server = Server::start(&data, &["--workers", "1"]).await;
    let done = server.wait_job(&id, is_final).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 1);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_whose_process_is_killed_completes_after_restart_without_duplicate_rows() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60", "--topology", "ring"]);
    let data = dir.path().join("data");
    let http = reqwest::Client::new();
    let args = ["--workers", "1", "--lease-secs", "1"];
    let port = free_port();
    let base = format!("http://127.0.0.1:{port}");
    let mut child = spawn_binary(&data, port, &args);
    wait_http(&http, &base).await;
    let rec = upload_to(&http, &base, &tracks).await;
    let job = submit_to(
        &http,
        &base,
        &json!({"recording_id": rec["id"], "params": slow_params(2.0)}),
    )
    .await;
    let id = job["id"].as_str().unwrap().to_string();
    wait_job(&http, &base, &id, |j| j["stage"] == "smooth").await;
    child.kill().unwrap(); // SIGKILL: no chance to clean up
    child.wait().unwrap();

    let port = free_port();
    let base = format!("http://127.0.0.1:{port}");
    let mut child = spawn_binary(&data, port, &args);
    wait_http(&http, &base).await;
    let done = wait_job(&http, &base, &id, is_final).await;
    let report = get_json(&http, &base, &format!("/v1/jobs/{id}/report")).await;
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 2, "the killed run counts as an attempt");
    let rows = Store::open(&data)
        .await
        .unwrap()
        .result_rows(&id)
        .await
        .unwrap();
    assert_eq!(rows["reports"], 1);
    assert_eq!(rows["verdicts"], 1);
    assert_eq!(rows["graph_metrics"], 1);
    assert_eq!(
        rows["turn_events"],
        report["turns"].as_array().unwrap().len() as i64
    );
    assert_eq!(
        rows["graph_edges"],
        report["graph"]["edges"].as_array().unwrap().len() as i64
    );
    assert_eq!(
        rows["segments"],
        report["segments"].as_array().unwrap().len() as i64
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_answers_429_with_retry_after() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let server = Server::start(
        &dir.path().join("data"),
        &["--workers", "0", "--max-queued", "2"],
    )
    .await;
    let rec = server.upload_ok(&tracks).await;
    for _ in 0..2 {
        server.submit_ok(json!({"recording_id": rec["id"]})).await;
    }
    let full = server
        .submit(json!({"recording_id": rec["id"]}), None)
        .await;
    assert_eq!(full.headers()["retry-after"], "5");
    assert_problem(full, StatusCode::TOO_MANY_REQUESTS, "queue is full").await;
    let list = server.json("/v1/jobs?state=queued").await;
    assert_eq!(list["items"].as_array().unwrap().len(), 2);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn listing_pages_through_every_job_once_and_filters() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let server = Server::start(&dir.path().join("data"), &["--workers", "0"]).await;
    let rec = server.upload_ok(&tracks).await;
    let mut made = Vec::new();
    for _ in 0..5 {
        made.push(server.submit_ok(json!({"recording_id": rec["id"]})).await["id"].clone());
    }
    let mut seen = Vec::new();
    let mut token: Option<String> = None;
    loop {
        let path = match &token {
            Some(t) => format!("/v1/jobs?page_size=2&page_token={t}"),
            None => "/v1/jobs?page_size=2".to_string(),
        };
        let page = server.json(&path).await;
        let items = page["items"].as_array().unwrap();
        assert!(items.len() <= 2);
        seen.extend(items.iter().map(|j| j["id"].clone()));
        // A job added between pages does not shift the pages that follow.
        if seen.len() == 2 {
            server.submit_ok(json!({"recording_id": rec["id"]})).await;
        }
        match page["next_page_token"].as_str() {
            Some(t) => token = Some(t.to_string()),
            None => break,
        }
    }
    made.reverse();
    assert_eq!(seen, made, "newest first, each once");
    let since = server
        .json("/v1/jobs?created_since=2000-01-01T00:00:00Z&state=queued")
        .await;
    assert_eq!(since["items"].as_array().unwrap().len(), 6);
    let until = server.json("/v1/jobs?created_until=2000-01-01").await;
    assert!(until["items"].as_array().unwrap().is_empty());
    let none = server.json("/v1/jobs?topology=star").await;
    assert!(none["items"].as_array().unwrap().is_empty());
    let by_rec = server
        .json(&format!(
            "/v1/jobs?recording_id={}",
            rec["id"].as_str().unwrap()
        ))
        .await;
    assert_eq!(by_rec["items"].as_array().unwrap().len(), 6);
    let stats = server.json("/v1/stats").await;
    assert_eq!(stats["jobs_by_state"]["queued"], 6);
    server.stop().await;
}

/// Sends raw bytes on a fresh connection and returns everything the server answers.
async fn raw_request(base: &str, request: &str) -> String {
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
    let mut stream = tokio::net::TcpStream::connect(base.trim_start_matches("http://"))
        .await
        .unwrap();
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    let _ = tokio::time::timeout(
        std::time::Duration::from_secs(10),
        stream.read_to_end(&mut out),
    )
    .await;
    String::from_utf8_lossy(&out).into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_input_is_a_problem_and_stores_nothing() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let data = dir.path().join("data");
    let server = Server::start(&data, &["--workers", "0", "--max-upload-bytes", "2000000"]).await;
    let mut bad_row = std::fs::read_to_string(&tracks).unwrap();
    let third = bad_row.lines().nth(2).unwrap().to_string();
    bad_row = bad_row.replacen(&third, "0.2,1,abc,0,0", 1);
    let mut zip = b"PK\x03\x04".to_vec();
    zip.extend([0u8; 64]);
    let cases: Vec<(Vec<u8>, &str, StatusCode, &str)> = vec![
        (
            bad_row.into_bytes(),
            "text/csv",
            StatusCode::UNPROCESSABLE_ENTITY,
            "line 3",
        ),
        (
            Vec::new(),
            "text/csv",
            StatusCode::UNPROCESSABLE_ENTITY,
            "empty",
        ),
        (
            b"t,id,x,y\n0,1,0,0\n".to_vec(),
            "text/csv",
            StatusCode::UNPROCESSABLE_ENTITY,
            "z",
        ),
        (
            b"{\"t\": 0, \"id\": \"1\"\n".to_vec(),
            "application/x-ndjson",
            StatusCode::UNPROCESSABLE_ENTITY,
            "line 1",
        ),
        (
            zip.clone(),
            "application/zip",
            StatusCode::UNPROCESSABLE_ENTITY,
            "stereo clip: the archive is damaged",
        ),
        (zip, "text/csv", StatusCode::UNPROCESSABLE_ENTITY, "archive"),
        (
            b"\x89PNG".to_vec(),
            "image/png",
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "image/png",
        ),
    ];
    for (body, media, status, needle) in cases {
        assert_problem(server.upload(body, media).await, status, needle).await;
    }
    // A declared length over the cap is refused before any of the body is read.
    let declared = raw_request(
        &server.base,
        "POST /v1/recordings HTTP/1.1\r\nHost: x\r\nContent-Type: text/csv\r\nContent-Length: 2000001\r\n\r\n",
    )
    .await;
    assert!(declared.starts_with("HTTP/1.1 413"), "{declared}");
    assert!(declared.contains("application/problem+json") && declared.contains("2000000"));
    // The body is left unread: the connection is closed, and the client is told so.
    assert!(
        declared.to_ascii_lowercase().contains("connection: close"),
        "{declared}"
    );
    // Streamed without a length: the cap holds while reading.
    let chunks =
        futures_util::stream::iter((0..21).map(|_| Ok::<_, std::io::Error>(vec![b'1'; 100_000])));
    let streamed = server
        .http
        .post(server.url("/v1/recordings"))
        .header("content-type", "text/csv")
        .body(reqwest::Body::wrap_stream(chunks))
        .send()
        .await
        .unwrap();
    assert_problem(streamed, StatusCode::PAYLOAD_TOO_LARGE, "2000000").await;

    let rec = server.upload_ok(&tracks).await;
    let id = rec["id"].clone();
    let submits: Vec<(Value, StatusCode, &str)> = vec![
        (
            json!({"recording_id": "rec_nope"}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "rec_nope",
        ),
        (
            json!({"recording_id": id, "params": {"tau": 7}}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "params.tau",
        ),
        (
            json!({"recording_id": id, "params": {"bogus": 1}}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "params.bogus",
        ),
        (
            json!({"recording_id": id, "params": [1]}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "params",
        ),
        (
            json!({"recording_id": id, "truth": {"topology": 3}}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "truth",
        ),
        (
            json!({"recording": id}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "recording",
        ),
    ];
    for (body, status, needle) in submits {
        assert_problem(server.submit(body, None).await, status, needle).await;
    }
    let not_json = server
        .http
        .post(server.url("/v1/jobs"))
        .header("content-type", "application/json")
        .body("{\"recording_id\": ")
        .send()
        .await
        .unwrap();
    assert_problem(not_json, StatusCode::BAD_REQUEST, "not JSON").await;
    let text = server
        .http
        .post(server.url("/v1/jobs"))
        .header("content-type", "text/plain")
        .body("hello")
        .send()
        .await
        .unwrap();
    assert_problem(text, StatusCode::UNSUPPORTED_MEDIA_TYPE, "application/json").await;
    let no_file = reqwest::multipart::Form::new().text("params", "{}");
    let no_file = server
        .http
        .post(server.url("/v1/jobs"))
        .multipart(no_file)
        .send()
        .await
        .unwrap();
    assert_problem(no_file, StatusCode::BAD_REQUEST, "no file part").await;
    let bad_params = reqwest::multipart::Form::new()
        .part(
            "file",
            reqwest::multipart::Part::bytes(b"t,id,x,y,z\n0,1,0,0,0\n".to_vec()).file_name("x.csv"),
        )
        .text("params", "{\"tau\": 9}");
    let bad_params = server
        .http
        .post(server.url("/v1/jobs"))
        .multipart(bad_params)
        .send()
        .await
        .unwrap();
    assert_problem(bad_params, StatusCode::UNPROCESSABLE_ENTITY, "params.tau").await;

    for (path, needle) in [
        ("/v1/jobs?state=done", "state"),
        ("/v1/jobs?topology=blob", "topology"),
        ("/v1/jobs?created_since=yesterday", "created_since"),
        ("/v1/jobs?page_size=0", "page_size"),
        ("/v1/jobs?page_token=zz", "page_token"),
        ("/v1/jobs?colour=red", "colour"),
        ("/v1/stats?bucket=week", "bucket"),
    ] {
        assert_problem(server.get(path).await, StatusCode::BAD_REQUEST, needle).await;
    }
    for (path, needle) in [
        ("/v1/jobs/job_nope", "job_nope"),
        ("/v1/jobs/job_nope/report", "job_nope"),
        ("/v1/nothing", "route"),
    ] {
        assert_problem(server.get(path).await, StatusCode::NOT_FOUND, needle).await;
    }
    let put = server
        .http
        .put(server.url("/v1/jobs"))
        .send()
        .await
        .unwrap();
    assert_problem(put, StatusCode::METHOD_NOT_ALLOWED, "method").await;

    let list = server.json("/v1/jobs").await;
    assert!(list["items"].as_array().unwrap().is_empty(), "{list}");
    assert_eq!(
        files_in(&data.join("recordings")),
        1,
        "only the good upload"
    );
    assert_eq!(files_in(&data.join("tmp")), 0);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deleting_jobs_and_recordings() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let data = dir.path().join("data");
    let server = Server::start(&data, &["--workers", "0"]).await;
    let rec = server.upload_ok(&tracks).await;
    let rec_path = format!("/v1/recordings/{}", rec["id"].as_str().unwrap());
    let job = server.submit_ok(json!({"recording_id": rec["id"]})).await;
    let job_path = format!("/v1/jobs/{}", job["id"].as_str().unwrap());
    let busy = server
        .http
        .delete(server.url(&rec_path))
        .send()
        .await
        .unwrap();
    assert_problem(busy, StatusCode::CONFLICT, "queued or running").await;
    let gone = server
        .http
        .delete(server.url(&job_path))
        .send()
        .await
        .unwrap();
    assert_eq!(gone.status(), StatusCode::NO_CONTENT);
    assert_problem(server.get(&job_path).await, StatusCode::NOT_FOUND, "no job").await;
    let gone = server
        .http
        .delete(server.url(&rec_path))
        .send()
        .await
        .unwrap();
    assert_eq!(gone.status(), StatusCode::NO_CONTENT);
    assert_problem(
        server.get(&rec_path).await,
        StatusCode::NOT_FOUND,
        "no recording",
    )
    .await;
    assert_eq!(files_in(&data.join("recordings")), 0);
    let again = server
        .http
        .delete(server.url(&rec_path))
        .send()
        .await
        .unwrap();
    assert_problem(again, StatusCode::NOT_FOUND, "no recording").await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_guard_writes_and_reads() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let server = Server::start_with_tokens(&dir.path().join("data")).await;
    let bytes = std::fs::read(&tracks).unwrap();
    let post = |token: Option<&str>| {
        let mut req = server
            .http
            .post(server.url("/v1/recordings"))
            .header("content-type", "text/csv")
            .body(bytes.clone());
        if let Some(t) = token {
            req = req.bearer_auth(t);
        }
        req.send()
    };
    let none = post(None).await.unwrap();
    assert!(
        none.headers()["www-authenticate"]
            .to_str()
            .unwrap()
            .starts_with("Bearer")
    );
    assert_problem(none, StatusCode::UNAUTHORIZED, "write").await;
    for wrong in ["r-secret", "w-secre"] {
        let r = post(Some(wrong)).await.unwrap();
        assert_problem(r, StatusCode::UNAUTHORIZED, "write").await;
    }
    for path in ["/v1/jobs", "/metrics"] {
        assert_problem(server.get(path).await, StatusCode::UNAUTHORIZED, "read").await;
    }
    assert_eq!(
        files_in(&server.data.join("recordings")),
        0,
        "nothing stored without the token"
    );
    assert_eq!(
        post(Some("w-secret")).await.unwrap().status(),
        StatusCode::CREATED
    );
    for token in ["r-secret", "w-secret"] {
        let r = server
            .http
            .get(server.url("/v1/jobs"))
            .bearer_auth(token)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{token}");
    }
    assert_eq!(server.get("/healthz").await.status(), StatusCode::OK);
    assert_eq!(server.get("/openapi.json").await.status(), StatusCode::OK);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_openapi_document_lists_every_route() {
    let dir = TempDir::new().unwrap();
    let server = Server::start(&dir.path().join("data"), &["--workers", "0"]).await;
    let doc = server.json("/openapi.json").await;
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    let paths = doc["paths"].as_object().unwrap();
    for (path, method) in [
        ("/v1/recordings", "post"),
        ("/v1/recordings/{id}", "get"),
        ("/v1/recordings/{id}", "delete"),
        ("/v1/jobs", "post"),
        ("/v1/jobs", "get"),
        ("/v1/jobs/{id}", "get"),
        ("/v1/jobs/{id}", "delete"),
        ("/v1/jobs/{id}/cancel", "post"),
        ("/v1/jobs/{id}/report", "get"),
        ("/v1/jobs/{id}/turns", "get"),
        ("/v1/jobs/{id}/graph", "get"),
        ("/v1/jobs/{id}/tracks", "get"),
        ("/v1/stats", "get"),
        ("/healthz", "get"),
        ("/readyz", "get"),
        ("/metrics", "get"),
    ] {
        assert!(paths[path].get(method).is_some(), "{method} {path}");
    }
    assert!(doc["components"]["schemas"]["Job"].is_object());
    assert!(doc["components"]["securitySchemes"]["bearer"].is_object());
    server.stop().await;
}

/// The shell blocks of the README's server walk-through, as written.
fn readme_curl_blocks() -> Vec<String> {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let from = readme
        .find("With the server running")
        .expect("the walk-through");
    let mut blocks = Vec::new();
    let mut rest = &readme[from..];
    for _ in 0..2 {
        let start = rest.find("```sh\n").expect("a shell block") + 6;
        let end = start + rest[start..].find("```").unwrap();
        blocks.push(rest[start..end].to_string());
        rest = &rest[end + 3..];
    }
    blocks
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_readme_curl_sequence_works_as_written() {
    let dir = TempDir::new().unwrap();
    let sim = dir.path().join("sim-out");
    let o = Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
        .args(["simulate", "--duration", "60", "--rate", "10", "--out"])
        .arg(&sim)
        .output()
        .unwrap();
    assert!(o.status.success());
    let server = Server::start(&dir.path().join("data"), &["--workers", "1"]).await;
    for (n, block) in readme_curl_blocks().into_iter().enumerate() {
        let script = block.replace("http://127.0.0.1:8080", &server.base);
        let cwd = dir.path().to_path_buf();
        let out = tokio::task::spawn_blocking(move || {
            Command::new("bash")
                .args(["-euo", "pipefail", "-c", &script])
                .current_dir(cwd)
                .output()
                .expect("bash and curl")
        })
        .await
        .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "block {n}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        if n == 0 {
            assert!(
                stdout.contains("\"schema\": \"swarmtopo.report/v1\""),
                "{stdout}"
            );
        } else {
            let job: Value = serde_json::from_str(&stdout).unwrap();
            assert_eq!(job["params"], json!({"tau": 0.5}));
            assert_eq!(job["has_truth"], true);
            let done = server.wait_job(job["id"].as_str().unwrap(), is_final).await;
            assert_eq!(done["state"], "succeeded", "{done}");
            let report = server
                .json(&format!("/v1/jobs/{}/report", job["id"].as_str().unwrap()))
                .await;
            assert!(
                report["evaluation"]["verdict_correct"].is_boolean(),
                "{report}"
            );
        }
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http1_and_http2_share_the_port() {
    let dir = TempDir::new().unwrap();
    let server = Server::start(&dir.path().join("data"), &["--workers", "0"]).await;
    let h2 = reqwest::Client::builder()
        .http2_prior_knowledge()
        .build()
        .unwrap();
    let r = h2.get(server.url("/v1/jobs")).send().await.unwrap();
    assert_eq!(r.version(), reqwest::Version::HTTP_2);
    assert_eq!(r.status(), StatusCode::OK);
    let r = server.get("/v1/jobs").await;
    assert_eq!(r.version(), reqwest::Version::HTTP_11);
    assert_eq!(r.status(), StatusCode::OK);
    server.stop().await;
}
