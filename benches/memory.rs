//! Peak memory of `swarmtopo analyze` on stereo clips of different lengths (800×800 JPEG,
//! 15 fps, 9 drones): the resident set must not grow with the clip. The clips are rendered into
//! a temporary folder, and the release binary's peak resident set (the kernel's `ru_maxrss`
//! for that process alone) is read when it exits.
//!
//! `cargo bench --bench memory` prints a table for 2- and 10-minute clips; `-- --minutes 1,3`
//! sets the lengths.

use std::path::Path;
use std::time::Instant;

use swarmtopo_sim::{FrameFormat, RenderConfig, SimConfig, render_clip, simulate};

/// Peak resident set of one run of `swarmtopo analyze CLIP`, MiB, and its wall time, s.
#[expect(
    clippy::zombie_processes,
    reason = "the child is waited for by wait4, which also reads its resource use"
)]
fn analyze_peak(clip: &Path) -> (f64, f64) {
    let started = Instant::now();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_swarmtopo"))
        .arg("analyze")
        .arg(clip)
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("swarmtopo runs");
    let pid = libc::pid_t::try_from(child.id()).expect("a pid");
    let mut status = 0;
    // SAFETY: rusage is plain data the call fills; the pid is our own child, waited for once.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let waited = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(waited, pid, "waited for the analysis");
    assert!(
        libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "the analysis of {} failed",
        clip.display()
    );
    // Linux counts ru_maxrss in KiB.
    (
        usage.ru_maxrss as f64 / 1024.0,
        started.elapsed().as_secs_f64(),
    )
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let minutes: Vec<f64> = args
        .iter()
        .position(|a| a == "--minutes")
        .and_then(|i| args.get(i + 1))
        .map(|s| s.split(',').filter_map(|m| m.parse().ok()).collect())
        .unwrap_or_else(|| vec![2.0, 10.0]);
    let dir = tempfile::tempdir().expect("a temporary folder");
    println!("| clip (800×800 JPEG, 15 fps, 9 drones) | archive | peak RSS | analyze |");
    println!("|---|---|---|---|");
    for m in minutes {
        let cfg = SimConfig {
            duration_s: m * 60.0,
            rate_hz: 15.0,
            arena_m: 4.0,
            speed_mps: 0.3,
            ..SimConfig::default()
        };
        let run = simulate(&cfg).expect("simulated flight");
        let path = dir.path().join(format!("clip-{m}min.zip"));
        let file = std::fs::File::create(&path).expect("clip file");
        let render = RenderConfig {
            format: FrameFormat::Jpeg(90),
            ..RenderConfig::default()
        };
        render_clip(
            &run,
            cfg.rate_hz,
            cfg.altitude_m,
            &render,
            std::io::BufWriter::new(file),
        )
        .expect("rendered clip");
        let size = std::fs::metadata(&path).expect("clip written").len();
        let (peak, seconds) = analyze_peak(&path);
        println!(
            "| {m} min ({} pairs) | {} MB | {peak:.0} MiB | {seconds:.1} s |",
            (m * 60.0 * 15.0) as usize,
            size / 1_000_000
        );
    }
}
