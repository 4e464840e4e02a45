//! A soak of `swarmtopo serve` (the release binary, its own process) under a mixed load: valid
//! clients reading jobs and submitting small flights, beside hostile ones that hold slow,
//! silent and stalled connections, flood made-up methods, send huge parameters, a million-column
//! header and 10 MB strings, and submit minutes-long jobs only to cancel them.
//!
//! `cargo bench --bench soak` runs `SWARMTOPO_SOAK_SECS` seconds (120 by default) and prints the
//! valid requests served, their failures and latency (median, p99), the hostile requests made,
//! the server's peak resident memory (VmHWM) and its open files at the end.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

#[path = "../tests/common/mod.rs"]
mod common;

use serde_json::{Value, json};
use tokio::io::AsyncWriteExt as _;
use tokio::sync::Mutex;

/// Valid clients, each in a loop of reads with an upload and submission now and then.
const VALID: usize = 8;

fn flight(seed: u64) -> Vec<u8> {
    common::flight_csv(30.0, seed)
}

fn status_of(pid: u32, key: &str) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        })
        .unwrap_or(0)
}

fn open_files(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

fn main() {
    let secs: u64 = std::env::var("SWARMTOPO_SOAK_SECS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(120);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(soak(Duration::from_secs(secs)));
}

async fn soak(length: Duration) {
    let dir = tempfile::TempDir::new().expect("temp dir");
    let port = common::free_port();
    let base = format!("http://127.0.0.1:{port}");
    let mut child = common::spawn_binary(
        &dir.path().join("data"),
        port,
        &[
            "--workers",
            "2",
            "--header-timeout-secs",
            "5",
            "--body-timeout-secs",
            "5",
            "--max-connections",
            "600",
            "--job-timeout-secs",
            "30",
        ],
    );
    let pid = child.id();
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(30))
        .build()
        .expect("client");
    common::wait_http(&http, &base).await;
    let rec = common::upload_to(&http, &base, &{
        let p = dir.path().join("seed.csv");
        std::fs::write(&p, flight(1)).expect("write");
        p
    })
    .await;
    let job = common::submit_to(&http, &base, &json!({"recording_id": rec["id"]})).await;
    let job_id = job["id"].as_str().expect("id").to_string();
    common::wait_job(&http, &base, &job_id, common::is_final).await;
    let rss_before = status_of(pid, "VmRSS:");
    println!(
        "swarmtopo serve (release binary), {} cores shared with the clients, {} s; {VALID} valid \
         clients; RSS before the load {} MiB",
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        length.as_secs(),
        rss_before / 1024
    );

    let stop = Arc::new(AtomicBool::new(false));
    let hostile = Arc::new(AtomicU64::new(0));
    let latencies: Arc<Mutex<Vec<f64>>> = Arc::new(Mutex::new(Vec::new()));
    let failures = Arc::new(AtomicU64::new(0));
    let flights: Arc<Vec<Vec<u8>>> = Arc::new((2..10).map(flight).collect());
    let addr = format!("127.0.0.1:{port}");
    let mut tasks = Vec::new();

    // Valid clients.
    for c in 0..VALID {
        let (http, base, job_id) = (http.clone(), base.clone(), job_id.clone());
        let (stop, latencies, failures, flights) = (
            stop.clone(),
            latencies.clone(),
            failures.clone(),
            flights.clone(),
        );
        tasks.push(tokio::spawn(async move {
            let mut k = 0usize;
            while !stop.load(Ordering::Relaxed) {
                k += 1;
                let started = Instant::now();
                let ok = match k % 100 {
                    0 => {
                        let body = flights[(c + k) % flights.len()].clone();
                        match http
                            .post(format!("{base}/v1/recordings"))
                            .header("content-type", "text/csv")
                            .body(body)
                            .send()
                            .await
                        {
                            Ok(r) if r.status().is_success() => {
                                let rec: Value = r.json().await.unwrap_or_default();
                                http.post(format!("{base}/v1/jobs"))
                                    .json(&json!({"recording_id": rec["id"]}))
                                    .send()
                                    .await
                                    .is_ok_and(|r| r.status().as_u16() == 202)
                            }
                            _ => false,
                        }
                    }
                    1..=49 => http
                        .get(format!("{base}/v1/jobs/{job_id}"))
                        .send()
                        .await
                        .is_ok_and(|r| r.status().is_success()),
                    50..=74 => http
                        .get(format!("{base}/v1/jobs?page_size=20"))
                        .send()
                        .await
                        .is_ok_and(|r| r.status().is_success()),
                    _ => http
                        .get(format!("{base}/healthz"))
                        .send()
                        .await
                        .is_ok_and(|r| r.status().is_success()),
                };
                if ok {
                    latencies
                        .lock()
                        .await
                        .push(started.elapsed().as_secs_f64() * 1000.0);
                } else {
                    failures.fetch_add(1, Ordering::Relaxed);
                }
            }
        }));
    }

    // Slow and silent connections, and bodies that stop: about 300 held at any time.
    for kind in 0..3usize {
        let (addr, stop, hostile) = (addr.clone(), stop.clone(), hostile.clone());
        tasks.push(tokio::spawn(async move {
            let mut held = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                if let Ok(mut c) = tokio::net::TcpStream::connect(&addr).await {
                    let _ = match kind {
                        0 => {
                            c.write_all(b"GET /v1/jobs HTTP/1.1\r\nHost: x\r\nX-Slow: ")
                                .await
                        }
                        1 => Ok(()),
                        _ => {
                            c.write_all(
                                b"POST /v1/recordings HTTP/1.1\r\nHost: x\r\n\
                                  Content-Type: text/csv\r\nContent-Length: 10000000\r\n\r\nt,id",
                            )
                            .await
                        }
                    };
                    held.push(c);
                    hostile.fetch_add(1, Ordering::Relaxed);
                }
                if held.len() > 100 {
                    held.remove(0);
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }));
    }

    // Floods and huge requests, one after another.
    {
        let (http, base, stop, hostile) =
            (http.clone(), base.clone(), stop.clone(), hostile.clone());
        let rec_id = rec["id"].clone();
        tasks.push(tokio::spawn(async move {
            let wide = common::wide_csv(1_000_000);
            let huge = "9".repeat(10 << 20);
            let mut k = 0u64;
            while !stop.load(Ordering::Relaxed) {
                k += 1;
                let _ = match k % 6 {
                    0 => {
                        http.post(format!("{base}/v1/recordings"))
                            .header("content-type", "text/csv")
                            .body(wide.clone())
                            .send()
                            .await
                    }
                    1 => {
                        http.post(format!("{base}/v1/jobs"))
                            .json(&json!({"recording_id": rec_id, "params": {"tau": huge}}))
                            .send()
                            .await
                    }
                    2 => {
                        http.post(format!("{base}/v1/jobs"))
                            .json(&json!({"recording_id": rec_id,
                                "params": {"em_iterations": 1e18, "smooth_ma_s": 1e9}}))
                            .send()
                            .await
                    }
                    3 => {
                        // A job minutes long, cancelled once it runs.
                        let r = http
                            .post(format!("{base}/v1/jobs"))
                            .json(&json!({"recording_id": rec_id,
                                "params": common::minutes_params()}))
                            .send()
                            .await;
                        if let Ok(r) = r {
                            let job: Value = r.json().await.unwrap_or_default();
                            tokio::time::sleep(Duration::from_secs(1)).await;
                            if let Some(id) = job["id"].as_str() {
                                let _ = http
                                    .post(format!("{base}/v1/jobs/{id}/cancel"))
                                    .send()
                                    .await;
                            }
                        }
                        continue;
                    }
                    _ => {
                        let m = reqwest::Method::from_bytes(format!("X{k}").as_bytes())
                            .expect("method");
                        http.request(m, format!("{base}/healthz")).send().await
                    }
                };
                hostile.fetch_add(1, Ordering::Relaxed);
            }
        }));
    }

    let start = Instant::now();
    let mut peak_fds = 0;
    let mut rss = Vec::new();
    let mut next_sample = Duration::ZERO;
    while start.elapsed() < length {
        tokio::time::sleep(Duration::from_millis(500)).await;
        peak_fds = peak_fds.max(open_files(pid));
        if start.elapsed() >= next_sample {
            rss.push(status_of(pid, "VmRSS:") / 1024);
            next_sample += length / 8;
        }
    }
    println!("server RSS over the run, MiB: {rss:?}");
    stop.store(true, Ordering::Relaxed);
    for t in tasks {
        let _ = t.await;
    }
    let served = latencies.lock().await.len();
    let mut lat = latencies.lock().await.clone();
    lat.sort_by(f64::total_cmp);
    let pct = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
    let healthy = http
        .get(format!("{base}/healthz"))
        .send()
        .await
        .is_ok_and(|r| r.status().is_success());
    println!(
        "valid: {served} requests served ({:.0}/s), {} failed; latency median {:.1} ms, p99 {:.1} ms, max {:.0} ms",
        served as f64 / length.as_secs_f64(),
        failures.load(Ordering::Relaxed),
        pct(0.5),
        pct(0.99),
        lat.last().copied().unwrap_or(0.0)
    );
    println!(
        "hostile: {} requests and connections; server peak RSS {} MiB, open files peak {peak_fds}, now {}; /healthz after: {}",
        hostile.load(Ordering::Relaxed),
        status_of(pid, "VmHWM:") / 1024,
        open_files(pid),
        if healthy { "200" } else { "no answer" }
    );
    let _ = child.kill();
    let _ = child.wait();
}
