//! Helpers shared by the server's black-box tests: simulated flights, a server on port 0, HTTP
//! calls and problem+json checks.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use clap::Parser as _;
use reqwest::StatusCode;
use serde_json::{Value, json};
use swarmtopo::cli::{Cli, Command as Sub};
use swarmtopo::serve::ServeArgs;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// Parameters that make a short flight slow to analyse (fine resampling and long smoothing
/// windows): seconds in the smoothing stage, so a job can be caught running.
pub fn slow_params(window_s: f64) -> Value {
    json!({"resample_hz": 100, "smooth_ma_s": window_s, "smooth_cc_s": window_s})
}

/// Parameters under every bound and the compute budget that keep 10 s or more of a 9-drone
/// flight in the smoothing stage for most of a minute (longer unoptimised): 1 kHz and
/// half-second windows, whose boundaries dominate.
pub fn minutes_params() -> Value {
    json!({"resample_hz": 1000, "smooth_ma_s": 0.5, "smooth_cc_s": 0.5})
}

/// A 9-drone flight of `duration_s` at 10 Hz simulated in-process, as CSV bytes.
pub fn flight_csv(duration_s: f64, seed: u64) -> Vec<u8> {
    let cfg = swarmtopo_sim::SimConfig {
        duration_s,
        rate_hz: 10.0,
        seed,
        ..swarmtopo_sim::SimConfig::default()
    };
    match swarmtopo_sim::simulate(&cfg).expect("simulate").observed {
        swarmtopo_pipeline::TrackInput::Labeled(t) => {
            swarmtopo_pipeline::tracks::tracks_to_csv(&t).into_bytes()
        }
        swarmtopo_pipeline::TrackInput::Unlabeled(_) => unreachable!("labeled by default"),
    }
}

/// A CSV body whose header names `columns` distinct columns and nothing a track needs, then
/// one row: what a hostile client sends to test the header check.
pub fn wide_csv(columns: usize) -> Vec<u8> {
    let mut body = (0..columns)
        .map(|i| format!("c{i}"))
        .collect::<Vec<_>>()
        .join(",")
        .into_bytes();
    body.extend_from_slice(b"\n0\n");
    body
}

/// A simulated flight written by the binary: the track file's path.
pub fn simulate(dir: &Path, extra: &[&str]) -> PathBuf {
    let out = dir.join("sim");
    let mut args = vec!["simulate", "--rate", "10", "--out", out.to_str().unwrap()];
    if !extra.contains(&"--duration") {
        args.extend(["--duration", "120"]);
    }
    args.extend_from_slice(extra);
    let o = Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
        .args(&args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out.join("tracks.csv")
}

pub fn serve_args(data_dir: &Path, extra: &[&str]) -> ServeArgs {
    let mut argv = vec![
        "swarmtopo",
        "serve",
        "--data-dir",
        data_dir.to_str().unwrap(),
    ];
    argv.extend_from_slice(extra);
    match Cli::try_parse_from(argv).unwrap().command {
        Sub::Serve(args) => *args,
        other => panic!("{other:?}"),
    }
}

/// Runs the binary with `args` off the async runtime (so a server in this process keeps
/// serving), asserts that it succeeded, and returns its stdout and stderr.
pub async fn swarmtopo_ok(args: &[&str]) -> (String, String) {
    let args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
    let out = tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
            .args(&args)
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{stderr}");
    (String::from_utf8(out.stdout).unwrap(), stderr)
}

/// What `swarmtopo analyze FILE --json` prints, with `--param` pairs.
pub async fn cli_report(tracks: &Path, params: &[&str]) -> String {
    let mut args = vec!["analyze", tracks.to_str().unwrap(), "--json"];
    for p in params {
        args.extend(["--param", p]);
    }
    swarmtopo_ok(&args).await.0
}

/// A server running in this process.
pub struct Server {
    pub base: String,
    pub data: PathBuf,
    pub http: reqwest::Client,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<anyhow::Result<()>>>,
}

impl Server {
    pub async fn start(data: &Path, extra: &[&str]) -> Server {
        let args = serve_args(data, extra);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (tx, rx) = oneshot::channel();
        let task = tokio::spawn(async move {
            swarmtopo::serve::run(&args, listener, async {
                let _ = rx.await;
            })
            .await
        });
        let server = Server {
            base,
            data: data.to_path_buf(),
            http: reqwest::Client::new(),
            stop: Some(tx),
            task: Some(task),
        };
        server.wait_ready().await;
        server
    }

    /// A server queueing jobs without running them, with the write token `w-secret` and the
    /// read token `r-secret`.
    pub async fn start_with_tokens(data: &Path) -> Server {
        let tokens = ["--write-token", "w-secret", "--read-token", "r-secret"];
        Server::start(data, &[&["--workers", "0"][..], &tokens].concat()).await
    }

    pub async fn wait_ready(&self) {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Ok(r) = self.http.get(self.url("/readyz")).send().await
                && r.status() == StatusCode::OK
            {
                return;
            }
            assert!(Instant::now() < deadline, "the server never became ready");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Triggers shutdown and waits for `run` to return.
    pub async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        self.task.take().unwrap().await.unwrap().unwrap();
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn upload(&self, bytes: Vec<u8>, content_type: &str) -> reqwest::Response {
        self.http
            .post(self.url("/v1/recordings"))
            .header("content-type", content_type)
            .body(bytes)
            .send()
            .await
            .unwrap()
    }

    pub async fn upload_ok(&self, path: &Path) -> Value {
        upload_to(&self.http, &self.base, path).await
    }

    pub async fn submit(&self, body: Value, key: Option<&str>) -> reqwest::Response {
        let mut req = self.http.post(self.url("/v1/jobs")).json(&body);
        if let Some(k) = key {
            req = req.header("idempotency-key", k);
        }
        req.send().await.unwrap()
    }

    pub async fn submit_ok(&self, body: Value) -> Value {
        submit_to(&self.http, &self.base, &body).await
    }

    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.http.get(self.url(path)).send().await.unwrap()
    }

    /// `GET path`'s body as text, whatever its status.
    pub async fn text(&self, path: &str) -> String {
        self.get(path).await.text().await.unwrap()
    }

    pub async fn json(&self, path: &str) -> Value {
        get_json(&self.http, &self.base, path).await
    }

    /// Polls a job until `done` holds of it.
    pub async fn wait_job(&self, id: &str, done: impl Fn(&Value) -> bool) -> Value {
        wait_job(&self.http, &self.base, id, done).await
    }

    /// Submits `body` and waits for the job to end: the job.
    pub async fn run_job(&self, body: Value) -> Value {
        let job = self.submit_ok(body).await;
        self.wait_job(job["id"].as_str().unwrap(), is_final).await
    }
}

/// Uploads the tracks file at `path` to the server at `base`: the recording.
pub async fn upload_to(http: &reqwest::Client, base: &str, path: &Path) -> Value {
    let r = http
        .post(format!("{base}/v1/recordings"))
        .header("content-type", "text/csv")
        .body(std::fs::read(path).unwrap())
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success(), "{:?}", r.text().await);
    r.json().await.unwrap()
}

/// Submits a job to the server at `base`: the job, accepted.
pub async fn submit_to(http: &reqwest::Client, base: &str, body: &Value) -> Value {
    let r = http
        .post(format!("{base}/v1/jobs"))
        .json(body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::ACCEPTED);
    r.json().await.unwrap()
}

/// `GET base + path`, answered 200 with JSON.
pub async fn get_json(http: &reqwest::Client, base: &str, path: &str) -> Value {
    let r = http.get(format!("{base}{path}")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK, "{path}");
    r.json().await.unwrap()
}

pub async fn wait_job(
    http: &reqwest::Client,
    base: &str,
    id: &str,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if let Ok(r) = http.get(format!("{base}/v1/jobs/{id}")).send().await
            && r.status() == StatusCode::OK
        {
            let job: Value = r.json().await.unwrap();
            if done(&job) {
                return job;
            }
        }
        assert!(Instant::now() < deadline, "job {id} never got there");
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
}

pub fn is_final(j: &Value) -> bool {
    matches!(
        j["state"].as_str(),
        Some("succeeded" | "failed" | "cancelled")
    )
}

/// Asserts a problem+json answer with this status whose detail contains `needle`.
pub async fn assert_problem(r: reqwest::Response, status: StatusCode, needle: &str) -> Value {
    assert_eq!(r.status(), status, "{needle}");
    assert_eq!(
        r.headers()["content-type"],
        "application/problem+json",
        "{needle}"
    );
    let p: Value = r.json().await.unwrap();
    assert_eq!(p["status"], status.as_u16());
    assert!(
        p["type"]
            .as_str()
            .unwrap()
            .starts_with("urn:swarmtopo:problem:")
    );
    assert!(p["title"].is_string());
    let detail = p["detail"].as_str().unwrap();
    assert!(detail.contains(needle), "{detail:?} lacks {needle:?}");
    p
}

pub fn files_in(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| d.count())
}

/// The binary, started on a free port of 127.0.0.1.
pub fn spawn_binary(data: &Path, port: u16, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
        .args([
            "serve",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--data-dir",
        ])
        .arg(data)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub async fn wait_http(http: &reqwest::Client, base: &str) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while http.get(format!("{base}/readyz")).send().await.is_err() {
        assert!(Instant::now() < deadline, "the binary never answered");
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
}
