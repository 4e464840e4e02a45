//! Valid but hostile requests: parameters that would exhaust the machine, and a job that kills
//! its process. Real servers on loopback, real SQLite files.

mod common;

use common::*;
use reqwest::StatusCode;
use serde_json::{Value, json};
use tempfile::TempDir;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn huge_parameters_are_refused_and_a_job_over_its_budget_fails_cleanly() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60"]);
    let s = Server::start(
        &dir.path().join("data"),
        &["--workers", "1", "--analysis-memory-mib", "16"],
    )
    .await;
    let rec = s.upload_ok(&tracks).await;
    // Each of these once passed validation and made the worker allocate hundreds of
    // gigabytes, or run for ever.
    for (name, value) in [
        ("smooth_ma_s", json!(1e9)),
        ("smooth_cc_s", json!(1e9)),
        ("resample_hz", json!(1e9)),
        ("em_iterations", json!(1_000_000_000_000_000_000u64)),
        ("turn_window_s", json!(1e6)),
        ("background_frames", json!(1_000_000_000)),
    ] {
        let r = s
            .submit(
                json!({"recording_id": rec["id"], "params": {name: value}}),
                None,
            )
            .await;
        assert_problem(r, StatusCode::UNPROCESSABLE_ENTITY, name).await;
    }
    assert_eq!(
        s.json("/v1/jobs").await["items"],
        json!([]),
        "nothing stored"
    );

    // Within every bound, but 9 drones × 60 s at 1 kHz is over a 16 MiB budget: the job fails
    // at once with the parameter and the limit named, and the server goes on serving.
    let done = s
        .run_job(json!({"recording_id": rec["id"], "params": {"resample_hz": 1000}}))
        .await;
    assert_eq!(done["state"], "failed", "{done}");
    let error = done["error"].as_str().unwrap();
    assert!(
        error.contains("resample_hz") && error.contains("budget"),
        "{error}"
    );
    assert_eq!(done["attempts"], 1, "a refusal is not retried");
    let ok = s.run_job(json!({"recording_id": rec["id"]})).await;
    assert_eq!(ok["state"], "succeeded", "{ok}");
    s.stop().await;
}

/// A job whose worker dies is quarantined: it runs again only alone, and a second death fails
/// it for good, while the job queued beside it is never taken down with it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_that_kills_its_process_twice_is_failed_and_runs_alone_in_between() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60", "--topology", "ring"]);
    let data = dir.path().join("data");
    let http = reqwest::Client::new();
    let args = ["--workers", "2", "--lease-secs", "1"];
    let start = || async {
        let port = free_port();
        let base = format!("http://127.0.0.1:{port}");
        let child = spawn_binary(&data, port, &args);
        wait_http(&http, &base).await;
        (child, base)
    };
    let (mut child, base) = start().await;
    let rec = upload_to(&http, &base, &tracks).await;
    let submit = |base: String, params: Value| {
        let http = http.clone();
        let body = json!({"recording_id": rec["id"], "params": params});
        async move {
            let j = submit_to(&http, &base, &body).await;
            j["id"].as_str().unwrap().to_string()
        }
    };
    let bad = submit(base.clone(), slow_params(3.0)).await;
    wait_job(&http, &base, &bad, |j| j["stage"] == "smooth").await;
    child.kill().unwrap();
    child.wait().unwrap();

    let (mut child, base) = start().await;
    // Once its lease runs out the job is quarantined, and runs again as soon as nothing else
    // runs; the job submitted then waits, although a second worker is idle.
    wait_job(&http, &base, &bad, |j| j["attempts"] == 2).await;
    let other = submit(base.clone(), json!({})).await;
    wait_job(&http, &base, &bad, |j| j["stage"] == "smooth").await;
    let beside = get_json(&http, &base, &format!("/v1/jobs/{other}")).await;
    assert_eq!(beside["state"], "queued", "{beside}");
    child.kill().unwrap();
    child.wait().unwrap();

    let (mut child, base) = start().await;
    let failed = wait_job(&http, &base, &bad, is_final).await;
    let done = wait_job(&http, &base, &other, is_final).await;
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(failed["state"], "failed", "{failed}");
    assert!(
        failed["error"].as_str().unwrap().contains("twice"),
        "{failed}"
    );
    assert_eq!(failed["attempts"], 2);
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 1, "the job beside it lost no attempt");
}

/// Cancel and the job timeout reach inside a stage: a job minutes long stops within seconds.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_and_the_job_timeout_stop_a_job_inside_its_stage() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60"]);
    let s = Server::start(
        &dir.path().join("data"),
        &["--workers", "1", "--job-timeout-secs", "4"],
    )
    .await;
    let rec = s.upload_ok(&tracks).await;
    let body = json!({"recording_id": rec["id"], "params": minutes_params()});
    // Bounds that leave minutes of work on the table if the stop waited for the stage's end.
    let within = std::time::Duration::from_secs(20);

    let job = s.submit_ok(body.clone()).await;
    let id = job["id"].as_str().unwrap();
    s.wait_job(id, |j| j["stage"] == "smooth").await;
    let asked = std::time::Instant::now();
    let r = s
        .http
        .post(s.url(&format!("/v1/jobs/{id}/cancel")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let done = s.wait_job(id, is_final).await;
    assert_eq!(done["state"], "cancelled", "{done}");
    assert!(
        asked.elapsed() < within,
        "cancel took {:?}",
        asked.elapsed()
    );

    let job = s.submit_ok(body).await;
    let id = job["id"].as_str().unwrap();
    let started = std::time::Instant::now();
    let done = s.wait_job(id, is_final).await;
    assert_eq!(done["state"], "failed", "{done}");
    let error = done["error"].as_str().unwrap();
    assert!(error.contains("job timeout of 4 s"), "{error}");
    assert_eq!(done["attempts"], 1, "a timed-out job is not retried");
    assert!(started.elapsed() < within, "took {:?}", started.elapsed());

    let ok = s.run_job(json!({"recording_id": rec["id"]})).await;
    assert_eq!(ok["state"], "succeeded", "{ok}");
    s.stop().await;
}

/// SIGTERM with no grace stops a job minutes from its end at once: the process exits, and the
/// job is back in the queue with its attempt not counted.
#[cfg(unix)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_stops_a_running_job_inside_its_stage() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60"]);
    let data = dir.path().join("data");
    let http = reqwest::Client::new();
    let port = free_port();
    let base = format!("http://127.0.0.1:{port}");
    let mut child = spawn_binary(
        &data,
        port,
        &["--workers", "1", "--shutdown-grace-secs", "0"],
    );
    wait_http(&http, &base).await;
    let rec = upload_to(&http, &base, &tracks).await;
    let job = submit_to(
        &http,
        &base,
        &json!({"recording_id": rec["id"], "params": minutes_params()}),
    )
    .await;
    let id = job["id"].as_str().unwrap();
    wait_job(&http, &base, id, |j| j["stage"] == "smooth").await;
    let status = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let asked = std::time::Instant::now();
    let exited = loop {
        if let Some(code) = child.try_wait().unwrap() {
            break code;
        }
        if asked.elapsed() > std::time::Duration::from_secs(20) {
            child.kill().unwrap();
            panic!("still running 20 s after SIGTERM");
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    };
    assert!(exited.success(), "{exited:?}");
    let s = Server::start(&data, &["--workers", "0"]).await;
    let back = s.json(&format!("/v1/jobs/{id}")).await;
    assert_eq!(back["state"], "queued", "{back}");
    assert_eq!(back["attempts"], 0, "{back}");
    s.stop().await;
}

/// Valid-looking but huge: a header of a million columns, a 10 MB parameter, repeated form
/// parts. Each gets its 4xx at once, with a short answer, and nothing is stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn huge_headers_strings_and_repeated_parts_get_short_refusals() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let data = dir.path().join("data");
    let s = Server::start(&data, &["--workers", "1"]).await;

    // A million distinct column names (7 MB): once compared pairwise, for hours.
    let p = assert_problem(
        s.upload(wide_csv(1_000_000), "text/csv").await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "1000000 columns, more than the 256 accepted",
    )
    .await;
    assert!(p["detail"].as_str().unwrap().len() < 500, "{p}");

    // A 10 MB value: refused, and not echoed back whole.
    let rec = s.upload_ok(&tracks).await;
    let huge = "9".repeat(10 << 20);
    let r = s
        .submit(
            json!({"recording_id": rec["id"], "params": {"tau": huge}}),
            None,
        )
        .await;
    let p = assert_problem(r, StatusCode::UNPROCESSABLE_ENTITY, "tau").await;
    let detail = p["detail"].as_str().unwrap();
    assert!(
        detail.len() <= 600 && detail.contains("bytes in all"),
        "{} bytes",
        detail.len()
    );

    // Two params (or truth) parts in one one-shot submission: which one counts is not guessed.
    for part in ["params", "truth"] {
        let form = reqwest::multipart::Form::new()
            .part(
                "file",
                reqwest::multipart::Part::bytes(std::fs::read(&tracks).unwrap())
                    .file_name("tracks.csv"),
            )
            .text(part, "{}")
            .text(part, "{}");
        let r = s
            .http
            .post(s.url("/v1/jobs"))
            .multipart(form)
            .send()
            .await
            .unwrap();
        assert_problem(
            r,
            StatusCode::BAD_REQUEST,
            &format!("more than one {part} part"),
        )
        .await;
    }
    assert_eq!(
        s.json("/v1/jobs").await["items"],
        json!([]),
        "no job stored"
    );
    assert_eq!(
        files_in(&data.join("recordings")),
        1,
        "only the good recording"
    );
    s.stop().await;
}

/// Reads from `stream` until the server closes it: what it sent. Panics past `within`.
async fn closed_within(stream: &mut tokio::net::TcpStream, within: std::time::Duration) -> String {
    use tokio::io::AsyncReadExt as _;
    let mut got = Vec::new();
    let read = tokio::time::timeout(within, async {
        let mut buf = [0u8; 4096];
        loop {
            match stream.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => got.extend_from_slice(&buf[..n]),
            }
        }
    })
    .await;
    assert!(read.is_ok(), "still open after {within:?}");
    String::from_utf8_lossy(&got).into_owned()
}

/// Slow or silent clients and floods of connections: each connection is closed (or answered
/// 408) within a few seconds, the connection cap holds, made-up methods do not grow
/// `/metrics`, and the server keeps serving.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_silent_and_flooding_clients_are_cut_off() {
    use tokio::io::AsyncWriteExt as _;
    let dir = TempDir::new().unwrap();
    let s = Server::start(
        &dir.path().join("data"),
        &[
            "--workers",
            "0",
            "--header-timeout-secs",
            "2",
            "--body-timeout-secs",
            "1",
            "--max-connections",
            "40",
        ],
    )
    .await;
    let addr = s.base.trim_start_matches("http://").to_string();
    let connect = || tokio::net::TcpStream::connect(addr.clone());
    let bound = std::time::Duration::from_secs(10);

    // Silent, slow headers, idle after a request.
    let mut silent = connect().await.unwrap();
    closed_within(&mut silent, bound).await;
    let mut slow = connect().await.unwrap();
    slow.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
        .await
        .unwrap();
    closed_within(&mut slow, bound).await;
    let mut idle = connect().await.unwrap();
    idle.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let answer = closed_within(&mut idle, bound).await;
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");

    // A body that stops arriving: 408, and nothing stored.
    let mut stalled = connect().await.unwrap();
    stalled
        .write_all(
            b"POST /v1/recordings HTTP/1.1\r\nHost: x\r\nContent-Type: text/csv\r\n\
              Content-Length: 100000\r\n\r\nt,id,x,y,z\n0,1,0,0,0\n",
        )
        .await
        .unwrap();
    let answer = closed_within(&mut stalled, bound).await;
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert_eq!(files_in(&s.data.join("recordings")), 0);

    // 200 silent connections against a cap of 40: those past the cap are closed at once, the
    // rest after the header timeout; then the server answers again.
    let mut flood = Vec::new();
    for _ in 0..200 {
        if let Ok(c) = connect().await {
            flood.push(c);
        }
    }
    // While the first 40 hold their slots, a new connection is closed unanswered.
    let mut probe = connect().await.unwrap();
    let _ = probe
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await;
    assert_eq!(
        closed_within(&mut probe, bound).await,
        "",
        "served past the cap"
    );
    let mut closed = 0;
    for c in &mut flood {
        closed_within(c, bound).await;
        closed += 1;
    }
    assert_eq!(closed, flood.len());
    let r = s.get("/healthz").await;
    assert_eq!(r.status(), StatusCode::OK);

    // Made-up methods share one label.
    for i in 0..50 {
        let method = reqwest::Method::from_bytes(format!("MADEUP{i}").as_bytes()).unwrap();
        let _ = s
            .http
            .request(method, s.url("/healthz"))
            .send()
            .await
            .unwrap();
    }
    let text = s.text("/metrics").await;
    assert!(!text.contains("MADEUP"), "made-up methods became labels");
    assert!(text.contains("method=\"other\""), "{text}");
    s.stop().await;
}

/// The recording's bytes on disk are the truth the jobs run on: a damaged file is found by its
/// SHA-256 before any analysis, the same upload repairs it, `/readyz` says when the database
/// file or the data dir is gone, and exports do not carry formulas into spreadsheets.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn damaged_recordings_are_refused_and_repaired_and_readiness_tells_the_truth() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60", "--topology", "star"]);
    // Drone 3 renamed to a formula a spreadsheet would run.
    let text = std::fs::read_to_string(&tracks).unwrap();
    let renamed: String = text
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() == 5 && f[1] == "3" {
                format!("{},=cmd|3,{},{},{}\n", f[0], f[2], f[3], f[4])
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let tracks = dir.path().join("renamed.csv");
    std::fs::write(&tracks, &renamed).unwrap();
    let data = dir.path().join("data");
    let s = Server::start(&data, &["--workers", "1"]).await;
    let rec = s.upload_ok(&tracks).await;
    let sha = rec["sha256"].as_str().unwrap().to_string();
    let stored = data.join("recordings").join(&sha);
    let body = json!({"recording_id": rec["id"]});

    // Changed on disk, size kept: refused before the analysis.
    let mut bytes = std::fs::read(&stored).unwrap();
    let last = bytes.len() - 2;
    bytes[last] = if bytes[last] == b'1' { b'2' } else { b'1' };
    std::fs::write(&stored, &bytes).unwrap();
    let job = s.run_job(body.clone()).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert!(job["error"].as_str().unwrap().contains("SHA-256"), "{job}");
    // Cut short: the same upload puts the whole file back.
    std::fs::write(&stored, &bytes[..100]).unwrap();
    let again = s.upload(std::fs::read(&tracks).unwrap(), "text/csv").await;
    assert_eq!(again.status(), StatusCode::OK, "the same recording");
    assert_eq!(std::fs::read(&stored).unwrap(), renamed.as_bytes());
    let job = s.run_job(body.clone()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let id = job["id"].as_str().unwrap();

    // Exports: the formula is neutralised in the tracks and the turns.
    let csv = s.text(&format!("/v1/jobs/{id}/tracks")).await;
    assert!(
        csv.contains(",'=cmd|3,") && !csv.contains(",=cmd"),
        "{:.300}",
        csv
    );
    let turns = s.text(&format!("/v1/jobs/{id}/turns?format=csv")).await;
    assert!(
        turns.contains("\n'=cmd|3,") && !turns.contains("\n=cmd"),
        "{turns:.300}"
    );

    // Readiness: the database file gone, then the data dir's upload folder unusable.
    assert_eq!(s.get("/readyz").await.status(), StatusCode::OK);
    let db = data.join("swarmtopo.db");
    std::fs::rename(&db, data.join("moved.db")).unwrap();
    assert_problem(
        s.get("/readyz").await,
        StatusCode::SERVICE_UNAVAILABLE,
        "swarmtopo.db",
    )
    .await;
    std::fs::rename(data.join("moved.db"), &db).unwrap();
    let tmp = data.join("tmp");
    std::fs::rename(&tmp, data.join("tmp-away")).unwrap();
    std::fs::write(&tmp, b"not a folder").unwrap();
    assert_problem(
        s.get("/readyz").await,
        StatusCode::SERVICE_UNAVAILABLE,
        "tmp",
    )
    .await;
    std::fs::remove_file(&tmp).unwrap();
    std::fs::rename(data.join("tmp-away"), &tmp).unwrap();
    assert_eq!(s.get("/readyz").await.status(), StatusCode::OK);
    s.stop().await;
}

/// One server per data dir: a second one on the same folder refuses to start, naming why,
/// instead of running jobs beside the first.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_server_on_the_same_data_dir_refuses_to_start() {
    let dir = TempDir::new().unwrap();
    let data = dir.path().join("data");
    let http = reqwest::Client::new();
    let port = free_port();
    let mut first = spawn_binary(&data, port, &["--workers", "0"]);
    wait_http(&http, &format!("http://127.0.0.1:{port}")).await;
    let second = tokio::task::spawn_blocking({
        let data = data.clone();
        move || {
            std::process::Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
                .args(["serve", "--listen", "127.0.0.1:0", "--data-dir"])
                .arg(&data)
                .output()
                .unwrap()
        }
    })
    .await
    .unwrap();
    first.kill().unwrap();
    first.wait().unwrap();
    assert!(!second.status.success());
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(
        stderr.contains("a swarmtopo server already runs on this data dir"),
        "{stderr}"
    );
}

/// Whether this machine lets a test make a mount namespace of its own (`unshare -rm`: root, or
/// user namespaces), where a small tmpfs can play a full disk.
fn can_make_mount_namespaces() -> bool {
    std::process::Command::new("unshare")
        .args(["-rm", "true"])
        .status()
        .is_ok_and(|s| s.success())
}

/// A full disk: an upload that does not fit gets 507 and leaves nothing behind, the next one
/// that fits is stored, and the server goes on. The data dir is a 4 MiB tmpfs in a mount
/// namespace of the server's own; on a machine that allows none the test says so and checks
/// nothing else.
#[cfg(target_os = "linux")]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_is_507_and_nothing_is_kept() {
    if !can_make_mount_namespaces() {
        eprintln!("no mount namespaces here (unshare -rm failed): the full-disk test cannot run");
        return;
    }
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "20"]);
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    let port = free_port();
    let base = format!("http://127.0.0.1:{port}");
    let mut child = std::process::Command::new("unshare")
        .args([
            "-rm",
            "sh",
            "-c",
            "mount -t tmpfs -o size=4m tmpfs \"$0\" && exec \"$1\" serve --listen \"127.0.0.1:$2\" --data-dir \"$0\" --workers 1",
        ])
        .arg(&data)
        .arg(env!("CARGO_BIN_EXE_swarmtopo"))
        .arg(port.to_string())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let http = reqwest::Client::new();
    wait_http(&http, &base).await;
    let too_big: Vec<u8> = b"t,id,x,y,z\n"
        .iter()
        .copied()
        .chain(std::iter::repeat_n(b'0', 6 << 20))
        .collect();
    let r = http
        .post(format!("{base}/v1/recordings"))
        .header("content-type", "text/csv")
        .body(too_big)
        .send()
        .await
        .unwrap();
    // Refused mid-body: the connection is not reused, or the next upload would meet it closed.
    assert_eq!(r.headers()["connection"], "close");
    let p = assert_problem(r, StatusCode::INSUFFICIENT_STORAGE, "disk is full").await;
    assert!(!p["detail"].as_str().unwrap().contains("tmp/"), "{p}");
    // The partial upload is gone: a recording that fits is stored, and the server is ready.
    let rec = upload_to(&http, &base, &tracks).await;
    assert_eq!(rec["kind"], "tracks");
    let ready = http.get(format!("{base}/readyz")).send().await.unwrap();
    assert_eq!(ready.status(), StatusCode::OK);
    child.kill().unwrap();
    child.wait().unwrap();
}

/// Results that cannot be stored fail the job with the reason, instead of leaving it running
/// until its lease runs out and it is run again to the same end. The database itself refuses
/// them here: a trigger aborts every insert of a report, as a full disk would.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn results_that_cannot_be_stored_fail_the_job() {
    use sqlx::ConnectOptions as _;
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "30"]);
    let data = dir.path().join("data");
    let s = Server::start(&data, &["--workers", "1"]).await;
    let rec = s.upload_ok(&tracks).await;
    let mut db = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(data.join("swarmtopo.db"))
        .connect()
        .await
        .unwrap();
    let refuse = "CREATE TRIGGER no_room BEFORE INSERT ON reports \
                  BEGIN SELECT RAISE(ABORT, 'no room for the report'); END";
    sqlx::query(refuse).execute(&mut db).await.unwrap();
    let body = json!({"recording_id": rec["id"]});
    let job = s.run_job(body.clone()).await;
    assert_eq!(job["state"], "failed", "{job}");
    let error = job["error"].as_str().unwrap();
    assert!(
        error.contains("the results could not be stored") && error.contains("no room"),
        "{error}"
    );
    assert_eq!(job["attempts"], 1, "{job}");
    sqlx::query("DROP TRIGGER no_room")
        .execute(&mut db)
        .await
        .unwrap();
    let job = s
        .run_job(json!({"recording_id": rec["id"], "params": {"tau": 0.6}}))
        .await;
    assert_eq!(job["state"], "succeeded", "{job}");
    s.stop().await;
}
