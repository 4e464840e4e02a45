//! The stereo front end's speed: stereo pairs per second for 800×800 JPEG and PNG clips,
//! decoding alone against the whole front end (decode, detect, match, triangulate, track),
//! both on the same two threads (one per camera), and one thread's luma decoding per image.
//!
//! `cargo bench --bench vision` prints a table; `-- --seconds S` sets the clip length
//! (default 20 s at 15 fps, 300 stereo pairs); `-- --clip PATH` measures an existing clip
//! archive instead of rendered ones (`benches/opencv_yardstick.py --decode-only PATH` times
//! OpenCV's libjpeg-turbo on the same images).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use swarmtopo::vision::{decode_only, tracks_from_clip};
use swarmtopo_pipeline::Params;
use swarmtopo_pipeline::clip::{Clip, ClipLimits, clip_from_archive, open_clip};
use swarmtopo_pipeline::vision::DetectorKind;
use swarmtopo_sim::{FrameFormat, RenderConfig, SimConfig, render_clip, simulate};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The value after `flag` in the arguments.
fn arg<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    let i = args.iter().position(|a| a == flag)?;
    args.get(i + 1).map(String::as_str)
}

/// Milliseconds one thread takes to read and decode one image (the left camera's, all of
/// them), median of 3 passes.
fn decode_one_thread_ms(clip: &Clip) -> f64 {
    let runs = (0..3)
        .map(|_| {
            let mut images = clip.images();
            let t = Instant::now();
            for f in &clip.frames {
                std::hint::black_box(images.decode_gray(f, false).expect("decodes"));
            }
            t.elapsed().as_secs_f64() * 1e3 / clip.frames.len() as f64
        })
        .collect();
    median(runs)
}

/// Prints one row: decoding alone and the whole front end, pairs/s (median of 3 each).
fn row(name: &str, megabytes: u64, clip: &Clip, drones: Option<usize>) {
    let params = Params::default();
    let pairs = clip.frames.len() as f64;
    let (mut decode, mut whole) = (Vec::new(), Vec::new());
    for _ in 0..3 {
        let t = Instant::now();
        decode_only(clip).expect("decodes");
        decode.push(pairs / t.elapsed().as_secs_f64());
        let t = Instant::now();
        let (tracks, _) = tracks_from_clip(
            clip,
            &params,
            &DetectorKind::Background,
            &mut |_| {},
            &AtomicBool::new(false),
        )
        .expect("front end");
        whole.push(pairs / t.elapsed().as_secs_f64());
        if let Some(drones) = drones {
            assert_eq!(tracks.tracks.len(), drones, "every drone tracked");
        }
    }
    let (d, w) = (median(decode), median(whole));
    println!(
        "| {name}, {megabytes} MB | {d:.0} pairs/s | {w:.0} pairs/s | {:.2}× | {:.2} ms |",
        d / w,
        decode_one_thread_ms(clip)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    println!(
        "| clip | decode only | whole front end | whole / decode | decode, one thread, per image |"
    );
    println!("|---|---|---|---|---|");
    if let Some(path) = arg(&args, "--clip") {
        let file = std::fs::File::open(path).expect("the clip opens");
        let megabytes = file.metadata().expect("its size").len() / 1_000_000;
        let clip = open_clip(Arc::new(file), ClipLimits::default()).expect("a clip");
        row(path, megabytes, &clip, None);
        return;
    }
    let seconds = arg(&args, "--seconds")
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
    for (name, format) in [
        ("800×800, 9 drones, JPEG q90", FrameFormat::Jpeg(90)),
        ("800×800, 9 drones, PNG", FrameFormat::Png),
    ] {
        let mut bytes = std::io::Cursor::new(Vec::new());
        let render = RenderConfig {
            format,
            ..RenderConfig::default()
        };
        render_clip(&run, cfg.rate_hz, cfg.altitude_m, &render, &mut bytes).expect("clip");
        let clip = clip_from_archive(bytes.get_ref(), ClipLimits::default()).expect("clip");
        let megabytes = bytes.get_ref().len() as u64 / 1_000_000;
        row(name, megabytes, &clip, Some(9));
    }
}
