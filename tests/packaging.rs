//! What operators run: the container files agree with the CLI, the Grafana dashboard asks only
//! for endpoints the server has, and `swarmtopo backup` gives a data dir a fresh server opens
//! with every job intact.

mod common;

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;

use common::*;
use reqwest::StatusCode;
use serde_json::{Value, json};
use tempfile::TempDir;

fn repo(path: &str) -> String {
    let full = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
    std::fs::read_to_string(&full).unwrap_or_else(|e| panic!("{}: {e}", full.display()))
}

fn swarmtopo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
        .args(args)
        .output()
        .unwrap()
}

/// Every environment variable `swarmtopo serve --help` documents.
fn serve_variables() -> BTreeSet<String> {
    let help = String::from_utf8(swarmtopo(&["serve", "--help"]).stdout).unwrap();
    // Help text wraps lines anywhere, also inside `[env: NAME=]`.
    let help = help.split_whitespace().collect::<Vec<_>>().join(" ");
    help.split("[env: ")
        .skip(1)
        .map(|rest| rest.split(['=', ']']).next().unwrap().to_string())
        .collect()
}

/// The Dockerfile's instructions, continuation lines joined, comments dropped.
fn dockerfile() -> Vec<(String, String)> {
    let text = repo("docker/Dockerfile").replace("\\\n", " ");
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (op, args) = l.split_once(' ').unwrap_or((l, ""));
            (op.to_ascii_uppercase(), args.trim().to_string())
        })
        .collect()
}

fn port_of(listen: &str) -> u16 {
    listen.rsplit(':').next().unwrap().parse().unwrap()
}

#[test]
fn the_dockerfile_agrees_with_the_cli() {
    let vars = serve_variables();
    assert!(
        vars.contains("SWARMTOPO_LISTEN") && vars.contains("SWARMTOPO_WORKERS"),
        "{vars:?}"
    );
    let ins = dockerfile();
    let all = |op: &str| -> Vec<&String> {
        ins.iter()
            .filter(|(o, _)| o == op)
            .map(|(_, a)| a)
            .collect()
    };
    assert_eq!(all("FROM").len(), 2, "multi-stage");
    assert!(
        all("RUN")
            .iter()
            .any(|r| r.contains("cargo build --release --locked")),
        "builds with the lock file"
    );
    let mut env = std::collections::BTreeMap::new();
    for line in all("ENV") {
        for pair in line.split_whitespace() {
            let (k, v) = pair.split_once('=').expect("ENV KEY=VALUE");
            assert!(
                vars.contains(k),
                "ENV {k} is not a setting of swarmtopo serve"
            );
            env.insert(k.to_string(), v.to_string());
        }
    }
    let port = port_of(&env["SWARMTOPO_LISTEN"]);
    assert!(
        env["SWARMTOPO_LISTEN"].starts_with("0.0.0.0:"),
        "listens beyond the container"
    );
    assert_eq!(all("EXPOSE"), vec![&port.to_string()]);
    assert_eq!(all("VOLUME"), vec![&env["SWARMTOPO_DATA_DIR"]]);
    let user = all("USER");
    assert!(
        user.len() == 1 && user[0] != "root" && user[0] != "0",
        "{user:?}"
    );
    let health = all("HEALTHCHECK");
    assert!(
        health.len() == 1 && health[0].contains(&format!("127.0.0.1:{port}/healthz")),
        "{health:?}"
    );
    let entry = all("ENTRYPOINT");
    let cmd = all("CMD");
    assert_eq!(entry, vec!["[\"swarmtopo\"]"]);
    assert_eq!(cmd, vec!["[\"serve\"]"]);
    // The command the image runs is one this binary accepts.
    assert!(swarmtopo(&["serve", "--help"]).status.success());
    // The copied binary is the one the build stage makes.
    assert!(
        all("COPY")
            .iter()
            .any(|c| c.contains("target/release/swarmtopo")),
        "{:?}",
        all("COPY")
    );
}

fn compose() -> serde_yaml_ng::Value {
    serde_yaml_ng::from_str(&repo("docker/compose.yaml")).unwrap()
}

#[test]
fn compose_agrees_with_the_cli_and_the_dockerfile() {
    let vars = serve_variables();
    let c = compose();
    let server = &c["services"]["swarmtopo"];
    assert_eq!(
        server["build"]["dockerfile"].as_str(),
        Some("docker/Dockerfile")
    );
    assert_eq!(server["build"]["context"].as_str(), Some(".."));
    let env = server["environment"].as_mapping().unwrap();
    for (k, _) in env {
        let k = k.as_str().unwrap();
        assert!(vars.contains(k), "{k} is not a setting of swarmtopo serve");
    }
    let listen = env[&serde_yaml_ng::Value::from("SWARMTOPO_LISTEN")]
        .as_str()
        .unwrap();
    let data = env[&serde_yaml_ng::Value::from("SWARMTOPO_DATA_DIR")]
        .as_str()
        .unwrap();
    let port = port_of(listen);
    let ports: Vec<&str> = server["ports"]
        .as_sequence()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert!(
        ports.iter().any(|p| p.ends_with(&format!(":{port}"))),
        "{ports:?}"
    );
    let volumes: Vec<&str> = server["volumes"]
        .as_sequence()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let (name, target) = volumes[0].split_once(':').unwrap();
    assert_eq!(target, data, "the named volume holds the data dir");
    assert!(
        c["volumes"].as_mapping().unwrap().contains_key(name),
        "volume {name} is declared"
    );
    let grace: f64 = env[&serde_yaml_ng::Value::from("SWARMTOPO_SHUTDOWN_GRACE_SECS")]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    let stop: f64 = server["stop_grace_period"]
        .as_str()
        .unwrap()
        .trim_end_matches('s')
        .parse()
        .unwrap();
    assert!(
        stop > grace,
        "docker waits longer than the server's own grace period"
    );

    // Grafana's datasource points at this service and port; its files are where compose mounts.
    let ds: serde_yaml_ng::Value = serde_yaml_ng::from_str(&repo(
        "docker/grafana/provisioning/datasources/swarmtopo.yaml",
    ))
    .unwrap();
    let url = ds["datasources"][0]["url"].as_str().unwrap();
    assert_eq!(url, format!("http://swarmtopo:{port}"));
    let grafana = &c["services"]["grafana"];
    for v in grafana["volumes"].as_sequence().unwrap() {
        let host = v.as_str().unwrap().split(':').next().unwrap();
        assert!(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("docker")
                .join(host)
                .is_dir(),
            "{host}"
        );
    }
    let provider: serde_yaml_ng::Value = serde_yaml_ng::from_str(&repo(
        "docker/grafana/provisioning/dashboards/swarmtopo.yaml",
    ))
    .unwrap();
    let path = provider["providers"][0]["options"]["path"]
        .as_str()
        .unwrap();
    assert!(
        grafana["volumes"].as_sequence().unwrap().iter().any(|v| v
            .as_str()
            .unwrap()
            .contains(&format!("./grafana/dashboards:{path}"))),
        "the dashboards folder is mounted where the provider looks"
    );
}

/// Every `url` of a dashboard query, recursively.
fn query_urls(v: &Value, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            if let (Some(Value::String(url)), Some(_)) = (m.get("url"), m.get("refId")) {
                out.push(url.clone());
            }
            m.values().for_each(|x| query_urls(x, out));
        }
        Value::Array(a) => a.iter().for_each(|x| query_urls(x, out)),
        _ => {}
    }
}

/// Whether a concrete path (`${var}` for a dashboard variable) fits an OpenAPI template.
fn fits(path: &str, template: &str) -> bool {
    let (a, b): (Vec<&str>, Vec<&str>) = (path.split('/').collect(), template.split('/').collect());
    a.len() == b.len()
        && a.iter()
            .zip(&b)
            .all(|(x, y)| x == y || (y.starts_with('{') && y.ends_with('}')))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_grafana_dashboard_queries_only_endpoints_that_exist() {
    let dash: Value =
        serde_json::from_str(&repo("docker/grafana/dashboards/swarmtopo.json")).unwrap();
    let mut urls = Vec::new();
    query_urls(&dash, &mut urls);
    assert!(urls.len() >= 5, "{urls:?}");
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60"]);
    let server = Server::start(&dir.path().join("data"), &["--workers", "1"]).await;
    let doc = server.json("/openapi.json").await;
    let paths = doc["paths"].as_object().unwrap();
    // One succeeded job, so every query can also be run for real.
    let rec = server.upload_ok(&tracks).await;
    let job = server.submit_ok(json!({"recording_id": rec["id"]})).await;
    let id = job["id"].as_str().unwrap();
    assert_eq!(server.wait_job(id, is_final).await["state"], "succeeded");
    for url in &urls {
        let (path, query) = url.split_once('?').unwrap_or((url, ""));
        let template = paths
            .keys()
            .find(|t| fits(path, t))
            .unwrap_or_else(|| panic!("{url}: no such endpoint in /openapi.json"));
        let get = &paths[template]["get"];
        assert!(get.is_object(), "{url}: not a GET endpoint");
        let params: BTreeSet<&str> = get["parameters"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|p| p["in"] == "query")
            .map(|p| p["name"].as_str().unwrap())
            .collect();
        for pair in query.split('&').filter(|p| !p.is_empty()) {
            let name = pair.split('=').next().unwrap();
            assert!(
                params.contains(name),
                "{url}: {template} has no query parameter {name}"
            );
        }
        // Run it, with the variables Grafana would fill in.
        let concrete = url
            .replace("${job}", id)
            .replace("${__from:date:iso}", "2000-01-01T00:00:00Z")
            .replace("${__to:date:iso}", "2100-01-01T00:00:00Z");
        let r = server.get(&concrete).await;
        assert_eq!(r.status(), StatusCode::OK, "{concrete}");
        let body: Value = r.json().await.unwrap();
        // The panel's root selector names a field the answer has.
        let target = dash["panels"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|p| p["targets"].as_array().unwrap())
            .find(|t| t["url"] == url.as_str())
            .unwrap();
        let root = target["root_selector"].as_str().unwrap();
        assert!(!body[root].is_null(), "{concrete}: no {root} in {body}");
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_backup_made_while_serving_opens_with_every_job_intact() {
    let dir = TempDir::new().unwrap();
    let tracks = simulate(dir.path(), &["--duration", "60"]);
    let data = dir.path().join("data");
    let server = Server::start(&data, &["--workers", "1", "--lease-secs", "1"]).await;
    let rec = server.upload_ok(&tracks).await;
    let done = server.submit_ok(json!({"recording_id": rec["id"]})).await;
    let done_id = done["id"].as_str().unwrap().to_string();
    server.wait_job(&done_id, is_final).await;
    let report = server
        .get(&format!("/v1/jobs/{done_id}/report"))
        .await
        .text()
        .await
        .unwrap();
    let running = server
        .submit_ok(json!({"recording_id": rec["id"], "params": slow_params(2.0)}))
        .await;
    let running_id = running["id"].as_str().unwrap().to_string();
    server
        .wait_job(&running_id, |j| j["stage"] == "smooth")
        .await;

    let dest = dir.path().join("backup");
    let (dest_s, data_s) = (dest.to_str().unwrap(), data.to_str().unwrap());
    let (said, _) = swarmtopo_ok(&["backup", dest_s, "--data-dir", data_s]).await;
    assert!(said.contains("2 jobs and 1 recordings"), "{said}");
    let before = server.json("/v1/jobs").await;
    server.stop().await;

    let again = swarmtopo(&[
        "backup",
        dest.to_str().unwrap(),
        "--data-dir",
        data.to_str().unwrap(),
    ]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));
    let nothing = swarmtopo(&[
        "backup",
        dir.path().join("b2").to_str().unwrap(),
        "--data-dir",
        dir.path().join("none").to_str().unwrap(),
    ]);
    assert!(!nothing.status.success());
    assert!(String::from_utf8_lossy(&nothing.stderr).contains("no database"));

    let restored = Server::start(&dest, &["--workers", "1", "--lease-secs", "1"]).await;
    let after = restored.json("/v1/jobs").await;
    let ids = |list: &Value| -> Vec<Value> {
        list["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| j["id"].clone())
            .collect()
    };
    assert_eq!(ids(&after), ids(&before));
    let copied = restored.json(&format!("/v1/jobs/{done_id}")).await;
    assert_eq!(copied, before["items"][1]);
    let same = restored
        .get(&format!("/v1/jobs/{done_id}/report"))
        .await
        .text()
        .await
        .unwrap();
    assert_eq!(same, report);
    // The job that was running when the copy was made is rescued and finished from the copied
    // recording.
    let finished = restored.wait_job(&running_id, is_final).await;
    assert_eq!(finished["state"], "succeeded", "{finished}");
    assert_eq!(
        restored
            .json(&format!("/v1/recordings/{}", rec["id"].as_str().unwrap()))
            .await,
        rec
    );
    restored.stop().await;
}
