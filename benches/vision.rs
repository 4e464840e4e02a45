//! The stereo front end's speed: stereo pairs per second for 800×800 JPEG and PNG clips,
//! decoding alone against the whole front end (decode, detect, match, triangulate, track),
//! both on the same two threads (one per camera).
//!
//! `cargo bench --bench vision` prints a table; `-- --seconds S` sets the clip length
//! (default 20 s at 15 fps, 300 stereo pairs).

use std::sync::atomic::AtomicBool;
use std::time::Instant;

use swarmtopo::vision::{decode_only, tracks_from_clip};
use swarmtopo_pipeline::Params;
use swarmtopo_pipeline::clip::{ClipLimits, clip_from_archive};
use swarmtopo_pipeline::vision::DetectorKind;
use swarmtopo_sim::{FrameFormat, RenderConfig, SimConfig, render_clip, simulate};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let cfg = SimConfig {
        duration_s: seconds,
        rate_hz: 15.0,
        arena_m: 4.0,
        speed_mps: 0.3,
        ..SimConfig::default()
    };
    let run = simulate(&cfg).expect("simulated flight");
    let params = Params::default();
    println!("| clip (800×800, 9 drones) | decode only | whole front end | whole / decode |");
    println!("|---|---|---|---|");
    for (name, format) in [
        ("JPEG q90", FrameFormat::Jpeg(90)),
        ("PNG", FrameFormat::Png),
    ] {
        let mut bytes = std::io::Cursor::new(Vec::new());
        let render = RenderConfig {
            format,
            ..RenderConfig::default()
        };
        render_clip(&run, cfg.rate_hz, cfg.altitude_m, &render, &mut bytes).expect("clip");
        let clip = clip_from_archive(bytes.get_ref(), ClipLimits::default()).expect("clip");
        let pairs = clip.frames.len() as f64;
        let (mut decode, mut whole) = (Vec::new(), Vec::new());
        for _ in 0..3 {
            let t = Instant::now();
            decode_only(&clip).expect("decodes");
            decode.push(pairs / t.elapsed().as_secs_f64());
            let t = Instant::now();
            let (tracks, _) = tracks_from_clip(
                &clip,
                &params,
                &DetectorKind::Background,
                &mut |_| {},
                &AtomicBool::new(false),
            )
            .expect("front end");
            whole.push(pairs / t.elapsed().as_secs_f64());
            assert_eq!(tracks.tracks.len(), 9, "every drone tracked");
        }
        let (d, w) = (median(decode), median(whole));
        println!(
            "| {name}, {} MB | {d:.0} pairs/s | {w:.0} pairs/s | {:.2}× |",
            bytes.get_ref().len() / 1_000_000,
            d / w
        );
    }
}
