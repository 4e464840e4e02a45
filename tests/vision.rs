//! Stereo clips end to end: rendered by `swarmtopo simulate --render`, analysed by
//! `swarmtopo analyze` and by the server, scored against the truth inside the clip.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{Server, assert_problem, cli_report, is_final};
use reqwest::StatusCode;
use serde_json::{Value, json};
use tempfile::TempDir;

/// Runs the binary, asserts that it succeeded, and returns its stdout.
fn swarmtopo(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap()
}

/// Renders a clip with the binary and returns its path.
fn render(dir: &Path, name: &str, args: &[&str]) -> PathBuf {
    let clip = dir.join(name);
    let mut argv = vec!["simulate", "--render", clip.to_str().unwrap()];
    argv.extend_from_slice(args);
    let out = swarmtopo(&argv);
    assert!(out.contains("stereo pairs"), "{out}");
    clip
}

fn analyze(clip: &Path, extra: &[&str]) -> Value {
    let mut argv = vec!["analyze", clip.to_str().unwrap(), "--json"];
    argv.extend_from_slice(extra);
    serde_json::from_str(&swarmtopo(&argv)).unwrap()
}

/// A short, small clip: 9 drones, 10 fps, 400×400 (the suite stays fast).
const SHORT: [&str; 6] = ["--fps", "10", "--size", "400", "--interval-max", "12"];

#[test]
fn rendered_clips_of_the_papers_topologies_give_the_right_verdict() {
    let dir = TempDir::new().unwrap();
    for (topology, truth, seed) in [
        ("star-arms", "star", "3"),
        ("ring", "ring", "4"),
        ("mesh", "mesh", "5"),
    ] {
        let mut args = SHORT.to_vec();
        args.extend(["--topology", topology, "--seed", seed, "--duration", "150"]);
        let clip = render(dir.path(), &format!("{topology}.zip"), &args);
        let tracks_out = dir.path().join(format!("{topology}.csv"));
        let r = analyze(&clip, &["--tracks-out", tracks_out.to_str().unwrap()]);
        assert_eq!(r["input"]["kind"], "stereo");
        assert_eq!(r["input"]["drones"], 9, "{topology}: {}", r["notes"]);
        assert_eq!(r["verdict"]["topology"], truth, "{topology}: {r}");
        let ev = &r["evaluation"];
        eprintln!(
            "{topology}: tracking {}, turns {}",
            ev["tracking"], ev["turns"]
        );
        assert_eq!(ev["verdict_correct"], true);
        assert!(ev["turns"]["recall"].as_f64().unwrap() > 0.9, "{ev}");
        let tracking = &ev["tracking"];
        let real = |k: &str| tracking[k].as_f64().unwrap();
        assert!(real("rmse_m") < 0.05, "{topology}: {tracking}");
        assert!(real("mota") > 0.98, "{topology}: {tracking}");
        // Drones of the simulator may fly closer than their own size: their images merge (the
        // front end splits a blob of two), and at a pass within a few centimetres they may
        // swap identities (0-4 switches in these flights, short swaps and swaps back).
        assert!(real("idf1") > 0.98, "{topology}: {tracking}");
        assert!(real("id_switches") <= 4.0, "{topology}: {tracking}");
        // The tracks the analysis used, as CSV t,id,x,y,z.
        let csv = std::fs::read_to_string(&tracks_out).unwrap();
        assert!(csv.starts_with("t,id,x,y,z\n"));
        assert!(csv.lines().count() > 9 * 1400, "{}", csv.lines().count());
    }
}

#[test]
fn identities_survive_static_occluders() {
    let dir = TempDir::new().unwrap();
    // Two flights: where several drones cross under one board, one flight alone swings IDF1 by
    // a few hundredths on the least change of a centroid (over ten such flights it ranged from
    // 0.89 to 1.00, mean 0.98).
    let mut idf1 = Vec::new();
    for seed in ["8", "3"] {
        let mut args = SHORT.to_vec();
        args.extend([
            "--topology",
            "ring",
            "--seed",
            seed,
            "--duration",
            "60",
            "--occluders",
            "2",
            "--occluder-size",
            "0.5",
        ]);
        let clip = render(dir.path(), &format!("occluded-{seed}.zip"), &args);
        let r = analyze(&clip, &[]);
        let tracking = &r["evaluation"]["tracking"];
        eprintln!(
            "occluded, seed {seed}: tracking {tracking}, notes {}",
            r["notes"]
        );
        // Drones pass under the boards (misses), yet come out under the identity they went
        // in with.
        assert!(
            tracking["matched"].as_u64() < tracking["truth_points"].as_u64(),
            "{tracking}"
        );
        assert!(tracking["id_switches"].as_u64().unwrap() <= 4, "{tracking}");
        assert!(tracking["idf1"].as_f64().unwrap() > 0.85, "{tracking}");
        assert!(tracking["rmse_m"].as_f64().unwrap() < 0.05, "{tracking}");
        idf1.push(tracking["idf1"].as_f64().unwrap());
    }
    let mean = idf1.iter().sum::<f64>() / idf1.len() as f64;
    assert!(mean > 0.9, "mean IDF1 {mean}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_analyses_an_uploaded_clip_as_the_cli_does_and_refuses_bad_ones() {
    let dir = TempDir::new().unwrap();
    let mut args = SHORT.to_vec();
    args.extend(["--topology", "ring", "--seed", "9", "--duration", "40"]);
    let clip = render(dir.path(), "clip.zip", &args);
    let server = Server::start(&dir.path().join("data"), &["--workers", "1"]).await;
    let uploaded = server
        .upload(std::fs::read(&clip).unwrap(), "application/zip")
        .await;
    assert_eq!(uploaded.status(), StatusCode::CREATED);
    let rec: Value = uploaded.json().await.unwrap();
    assert_eq!(rec["kind"], "stereo");
    let job = server.submit_ok(json!({"recording_id": rec["id"]})).await;
    let id = job["id"].as_str().unwrap();
    let done = server.wait_job(id, is_final).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    let report = server
        .get(&format!("/v1/jobs/{id}/report"))
        .await
        .text()
        .await
        .unwrap();
    let cli = cli_report(&clip, &[]).await;
    assert_eq!(report.trim_end(), cli.trim_end(), "byte for byte");
    let cli: Value = serde_json::from_str(&cli).unwrap();
    assert!(cli["evaluation"]["tracking"]["rmse_m"].as_f64().unwrap() < 0.05);
    let tracks = server.get(&format!("/v1/jobs/{id}/tracks")).await;
    assert_eq!(tracks.status(), StatusCode::OK);
    assert!(tracks.text().await.unwrap().starts_with("t,id,x,y,z\n"));

    // A clip with a frame missing its right image: 422 naming the entry, nothing kept.
    let bytes = std::fs::read(&clip).unwrap();
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes)).unwrap();
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    for i in 0..archive.len() {
        let entry = archive.by_index_raw(i).unwrap();
        if entry.name().unwrap() != "right/000003.jpg" {
            w.raw_copy_file(entry).unwrap();
        }
    }
    let broken = w.finish().unwrap().into_inner();
    let before = std::fs::read_dir(dir.path().join("data/recordings"))
        .unwrap()
        .count();
    assert_problem(
        server.upload(broken, "application/zip").await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "left/000003.jpg",
    )
    .await;
    let after = std::fs::read_dir(dir.path().join("data/recordings"))
        .unwrap()
        .count();
    assert_eq!(before, after, "nothing stored");
    server.stop().await;

    // Frames over the server's pixel cap are refused at upload; frames the front end could not
    // hold within the memory budget fail the job at once, naming the size and the budget.
    let capped = Server::start(
        &dir.path().join("capped"),
        &[
            "--workers",
            "1",
            "--max-frame-pixels",
            "1000",
            "--analysis-memory-mib",
            "1",
        ],
    )
    .await;
    assert_problem(
        capped
            .upload(std::fs::read(&clip).unwrap(), "application/zip")
            .await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "over the limit of 1000 pixels per frame",
    )
    .await;
    capped.stop().await;
    let tight = Server::start(
        &dir.path().join("tight"),
        &["--workers", "1", "--analysis-memory-mib", "1"],
    )
    .await;
    let rec: Value = tight
        .upload(std::fs::read(&clip).unwrap(), "application/zip")
        .await
        .json()
        .await
        .unwrap();
    let done = tight.run_job(json!({"recording_id": rec["id"]})).await;
    assert_eq!(done["state"], "failed", "{done}");
    let error = done["error"].as_str().unwrap();
    assert!(
        error.contains("pixels need about") && error.contains("--analysis-memory-mib"),
        "{error}"
    );
    tight.stop().await;
}
