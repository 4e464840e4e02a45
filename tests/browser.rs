//! The dashboard in a real headless browser (Debian's chromium, driven over the Chrome DevTools
//! Protocol): upload a simulated flight through the page, wait for the job, and check that the
//! page shows the report's verdict, graph and turn events. Screenshots of each view are written
//! to `target/tmp/screenshots/` (and to `$SWARMTOPO_SCREENSHOTS` when set, e.g. `docs/screenshots`).

mod common;

use std::io::{BufRead as _, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use common::*;
use serde_json::{Value, json};
use tempfile::TempDir;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// A headless chromium and one page of it.
struct Browser {
    child: Child,
    ws: WebSocket<MaybeTlsStream<TcpStream>>,
    session: String,
    next: u64,
    _profile: TempDir,
}

fn chromium() -> &'static str {
    ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|exe| {
            Command::new(exe)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        })
        .expect("the browser tests need chromium (Debian: apt-get install chromium)")
}

impl Browser {
    fn launch() -> Browser {
        let profile = TempDir::new().unwrap();
        let mut child = Command::new(chromium())
            .args([
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--no-first-run",
                "--remote-debugging-port=0",
                "--window-size=1300,1000",
            ])
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg("about:blank")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(url) = line.strip_prefix("DevTools listening on ") {
                    let _ = tx.send(url.trim().to_string());
                }
            }
        });
        let url = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("chromium's DevTools address");
        let (ws, _) = tungstenite::connect(url.as_str()).unwrap();
        let mut b = Browser {
            child,
            ws,
            session: String::new(),
            next: 0,
            _profile: profile,
        };
        let target = b.call("Target.createTarget", json!({"url": "about:blank"}));
        let attached = b.call(
            "Target.attachToTarget",
            json!({"targetId": target["targetId"], "flatten": true}),
        );
        b.session = attached["sessionId"].as_str().unwrap().to_string();
        b.call("Page.enable", json!({}));
        b.call("Runtime.enable", json!({}));
        b.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": 1300, "height": 1000, "deviceScaleFactor": 1, "mobile": false}),
        );
        b
    }

    /// One CDP command on the page (or the browser, before a page is attached).
    fn call(&mut self, method: &str, params: Value) -> Value {
        self.next += 1;
        let id = self.next;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if !self.session.is_empty() {
            msg["sessionId"] = json!(self.session);
        }
        self.ws.send(Message::text(msg.to_string())).unwrap();
        loop {
            let reply = self.ws.read().unwrap();
            let Ok(text) = reply.to_text() else { continue };
            let v: Value = serde_json::from_str(text).unwrap();
            if v["id"] == id {
                assert!(v["error"].is_null(), "{method}: {}", v["error"]);
                return v["result"].clone();
            }
        }
    }

    /// The value of a JavaScript expression (promises awaited).
    fn eval(&mut self, expr: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": expr, "returnByValue": true, "awaitPromise": true}),
        );
        assert!(
            r["exceptionDetails"].is_null(),
            "{expr}: {}",
            r["exceptionDetails"]
        );
        r["result"]["value"].clone()
    }

    /// Waits until the expression is truthy; returns its value.
    fn wait_for(&mut self, expr: &str) -> Value {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let v = self.eval(expr);
            if !(v.is_null() || v == json!(false) || v == json!(0) || v == json!("")) {
                return v;
            }
            assert!(Instant::now() < deadline, "never true: {expr}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn navigate(&mut self, url: &str) {
        self.call("Page.navigate", json!({"url": url}));
        self.wait_for("document.readyState === 'complete'");
    }

    fn set_file(&mut self, selector: &str, path: &Path) {
        let root = self.call("DOM.getDocument", json!({"depth": 0}));
        let node = self.call(
            "DOM.querySelector",
            json!({"nodeId": root["root"]["nodeId"], "selector": selector}),
        );
        self.call(
            "DOM.setFileInputFiles",
            json!({"nodeId": node["nodeId"], "files": [path.to_str().unwrap()]}),
        );
    }

    /// A PNG of the whole page.
    fn screenshot(&mut self, name: &str) {
        let shot = self.call(
            "Page.captureScreenshot",
            json!({"format": "png", "captureBeyondViewport": true}),
        );
        let png = base64::engine::general_purpose::STANDARD
            .decode(shot["data"].as_str().unwrap())
            .unwrap();
        assert!(png.starts_with(b"\x89PNG"));
        let mut dirs = vec![PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("screenshots")];
        if let Ok(extra) = std::env::var("SWARMTOPO_SCREENSHOTS") {
            dirs.push(Path::new(env!("CARGO_MANIFEST_DIR")).join(extra));
        }
        for dir in dirs {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join(name), &png).unwrap();
        }
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs blocking browser work off the async runtime that serves the page.
async fn with_browser<T: Send + 'static>(f: impl FnOnce(&mut Browser) -> T + Send + 'static) -> T {
    tokio::task::spawn_blocking(move || f(&mut Browser::launch()))
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_shows_what_the_report_says() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--topology", "star", "--seed", "2"]);
    let truth = tracks.with_file_name("truth.json");
    let server = Server::start(&dir.path().join("data"), &["--workers", "1"]).await;
    // Two more analyses, submitted over REST, for the overview.
    for (name, topology) in [("ring", "ring"), ("mesh", "mesh")] {
        let other = dir.path().join(name);
        std::fs::create_dir_all(&other).unwrap();
        let path = simulate(&other, &["--topology", topology, "--seed", "2"]);
        let rec = server.upload_ok(&path).await;
        let job = server.submit_ok(json!({"recording_id": rec["id"]})).await;
        server.wait_job(job["id"].as_str().unwrap(), is_final).await;
    }
    let base = server.base.clone();
    let (job_id, page) = with_browser(move |b| {
        b.navigate(&format!("{base}/"));
        b.wait_for("document.querySelector('#upload-form') !== null");
        b.set_file("#upload-file", &tracks);
        b.set_file("#upload-truth", &truth);
        b.eval("document.querySelector('#upload-form button[type=submit]').click()");
        let id = b.wait_for(
            "document.querySelector('#upload-status').textContent.match(/queued (job_\\w+)/)?.[1] ?? null",
        );
        let id = id.as_str().unwrap().to_string();
        b.wait_for(&format!(
            "document.querySelector('tr[data-job=\"{id}\"]')?.dataset.state === 'succeeded'"
        ));
        let row_topology = b.eval(&format!(
            "document.querySelector('tr[data-job=\"{id}\"] .topology').textContent"
        ));
        b.screenshot("jobs.png");

        b.eval(&format!("document.querySelector('a[href=\"#/jobs/{id}\"]').click()"));
        b.wait_for("document.querySelector('#verdict') !== null");
        let page = json!({
            "row_topology": row_topology,
            "verdict": b.eval("document.querySelector('#verdict').textContent"),
            "confidence": b.eval("document.querySelector('#confidence').textContent"),
            "edges": b.eval("[...document.querySelectorAll('#graph line.edge')].map(e => [e.dataset.source, e.dataset.target])"),
            "nodes": b.eval("document.querySelectorAll('#graph circle.node').length"),
            "turns": b.eval("document.querySelectorAll('#scatter circle.turn').length"),
            "turn_points": b.eval("document.querySelectorAll('#tracks circle.turn-point').length"),
            "segments": b.eval("document.querySelectorAll('#segments rect.segment').length"),
            "evaluation": b.eval("document.querySelector('#evaluation').textContent"),
        });
        b.screenshot("analysis.png");

        b.navigate(&format!("{base}/#/overview"));
        b.wait_for("document.querySelector('#by-state') !== null");
        let succeeded = b.eval(
            "document.querySelector('#by-state [data-key=succeeded] .verdict').textContent",
        );
        let bars = b.eval("document.querySelectorAll('#over-time rect.bucket').length");
        b.screenshot("overview.png");
        let mut page = page;
        page["overview_succeeded"] = succeeded;
        page["overview_bars"] = bars;
        (id, page)
    })
    .await;

    let report = server.json(&format!("/v1/jobs/{job_id}/report")).await;
    let topology = report["verdict"]["topology"].as_str().unwrap();
    assert_eq!(page["row_topology"], topology);
    assert_eq!(page["verdict"], topology);
    assert_eq!(
        page["confidence"],
        format!("{:.2}", report["verdict"]["confidence"].as_f64().unwrap())
    );
    let mut want: Vec<Value> = report["graph"]["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| json!([e["source"], e["target"]]))
        .collect();
    let mut got = page["edges"].as_array().unwrap().clone();
    want.sort_by_key(Value::to_string);
    got.sort_by_key(Value::to_string);
    assert!(!want.is_empty());
    assert_eq!(got, want, "the graph has the report's edges");
    assert_eq!(
        page["nodes"],
        report["graph"]["nodes"].as_array().unwrap().len()
    );
    let turns = report["turns"].as_array().unwrap().len();
    assert!(turns > 0);
    assert_eq!(page["turns"], turns, "one mark per turn event");
    assert_eq!(page["turn_points"], turns);
    assert_eq!(
        page["segments"],
        report["segments"].as_array().unwrap().len()
    );
    let ev = page["evaluation"].as_str().unwrap();
    assert!(
        ev.contains("Against the truth") && ev.contains("Verdict"),
        "{ev}"
    );
    assert_eq!(page["overview_succeeded"], "3");
    assert!(page["overview_bars"].as_u64().unwrap() >= 1);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_asks_for_the_token_a_server_needs() {
    let dir = TempDir::new().unwrap();
    let server = Server::start_with_tokens(&dir.path().join("data")).await;
    let base = server.base.clone();
    let (asked, table_after) = with_browser(move |b| {
        b.navigate(&format!("{base}/"));
        let asked = b.wait_for("!document.querySelector('#token-box').hidden");
        b.eval("document.querySelector('#token-input').value = 'w-secret'");
        b.eval("document.querySelector('#token-form button').click()");
        let table = b.wait_for(
            "document.querySelector('#token-box').hidden && document.querySelector('#jobs tbody') !== null",
        );
        (asked, table)
    })
    .await;
    assert_eq!(asked, json!(true));
    assert_eq!(table_after, json!(true));
    server.stop().await;
}
