//! Rendered stereo clips read back by the pipeline: the archive is a valid clip, the detector
//! finds every drone where the rig projects it, and the pair triangulates back onto the truth.

use nalgebra::Vector3;
use swarmtopo_pipeline::Params;
use swarmtopo_pipeline::clip::{ClipLimits, clip_from_archive};
use swarmtopo_pipeline::detect::Detector as _;
use swarmtopo_pipeline::vision::{
    FrontStats, background_indices, frame_points, match_settings, side_detector,
};
use swarmtopo_sim::{FrameFormat, RenderConfig, SimConfig, render_clip, simulate};

fn flight(seconds: f64, fps: f64) -> (SimConfig, swarmtopo_sim::SimRun) {
    let cfg = SimConfig {
        duration_s: seconds,
        rate_hz: fps,
        arena_m: 4.0,
        speed_mps: 0.3,
        seed: 7,
        ..SimConfig::default()
    };
    let run = simulate(&cfg).unwrap();
    (cfg, run)
}

fn render(run: &swarmtopo_sim::SimRun, cfg: &SimConfig, r: &RenderConfig) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    let summary = render_clip(run, cfg.rate_hz, cfg.altitude_m, r, &mut out).unwrap();
    assert_eq!(summary.frames, run.truth_tracks.tracks[0].points.len());
    out.into_inner()
}

#[test]
fn a_rendered_clip_is_a_clip_with_its_truth_and_the_drones_in_view() {
    let (cfg, run) = flight(3.0, 5.0);
    let r = RenderConfig {
        size_px: 320,
        ..RenderConfig::default()
    };
    let bytes = render(&run, &cfg, &r);
    let clip = clip_from_archive(&bytes, ClipLimits::default()).unwrap();
    assert_eq!(clip.frames.len(), 15);
    assert_eq!((clip.rig.width, clip.rig.height), (320, 320));
    assert_eq!(clip.rig.fps, 5.0);
    assert_eq!(clip.truth.as_ref(), Some(&run.truth));
    assert_eq!(clip.truth_tracks.as_ref().unwrap().tracks.len(), 9);
    for (k, f) in clip.frames.iter().enumerate() {
        assert!((f.t - k as f64 / 5.0).abs() < 1e-12);
        assert!(f.left_entry.ends_with(".jpg"));
    }
    // The fitted field of view keeps every drone inside both images.
    for track in &run.truth_tracks.tracks {
        for p in &track.points {
            let (ul, ur, v) = clip.rig.project_world(Vector3::new(p.x, p.y, p.z)).unwrap();
            for u in [ul, ur, v] {
                assert!((0.0..320.0).contains(&u), "{u} px is out of view");
            }
        }
    }
    // Same settings, same bytes.
    assert_eq!(render(&run, &cfg, &r), bytes);
}

#[test]
fn the_detector_finds_every_drone_and_the_pair_triangulates_onto_the_truth() {
    let (cfg, run) = flight(8.0, 5.0);
    for format in [FrameFormat::Jpeg(90), FrameFormat::Png] {
        let r = RenderConfig {
            size_px: 400,
            format,
            ..RenderConfig::default()
        };
        let clip = clip_from_archive(&render(&run, &cfg, &r), ClipLimits::default()).unwrap();
        let params = Params::default();
        let idx = background_indices(clip.frames.len(), params.background_frames);
        let mut images = clip.images();
        let mut det = [false, true].map(|right| {
            let frames: Vec<_> = idx
                .iter()
                .map(|&k| images.decode_gray(&clip.frames[k], right).unwrap())
                .collect();
            side_detector(&frames, &params).unwrap()
        });
        let truth = clip.truth_tracks.as_ref().unwrap();
        let mut stats = FrontStats::default();
        let mut worst_px: f64 = 0.0;
        let mut worst_m: f64 = 0.0;
        for (k, frame) in clip.frames.iter().enumerate() {
            let left = det[0]
                .detect(&images.decode_gray(frame, false).unwrap())
                .unwrap();
            let right = det[1]
                .detect(&images.decode_gray(frame, true).unwrap())
                .unwrap();
            assert_eq!(left.len(), 9, "frame {k}: {left:?}");
            assert_eq!(right.len(), 9, "frame {k}");
            // Each drone is found where the rig projects it.
            for track in &truth.tracks {
                let p = track.points[k];
                let (ul, ur, v) = clip.rig.project_world(Vector3::new(p.x, p.y, p.z)).unwrap();
                for (dets, u) in [(&left, ul), (&right, ur)] {
                    let near = dets
                        .iter()
                        .map(|d| (d.u - u).hypot(d.v - v))
                        .fold(f64::INFINITY, f64::min);
                    worst_px = worst_px.max(near);
                }
            }
            let points = frame_points(
                &clip.rig,
                frame.t,
                &left,
                &right,
                &match_settings(&params),
                &mut stats,
            );
            assert_eq!(points.len(), 9, "frame {k}: every drone triangulated");
            for q in &points {
                let nearest = truth
                    .tracks
                    .iter()
                    .map(|t| {
                        let p = t.points[k];
                        ((p.x - q.x).powi(2) + (p.y - q.y).powi(2) + (p.z - q.z).powi(2)).sqrt()
                    })
                    .fold(f64::INFINITY, f64::min);
                worst_m = worst_m.max(nearest);
            }
        }
        assert!(worst_px < 0.5, "{format:?}: a centroid {worst_px} px off");
        assert!(worst_m < 0.05, "{format:?}: a point {worst_m} m off");
        assert_eq!(stats.matched, 9 * clip.frames.len());
    }
}

#[test]
fn occluders_hide_drones_that_fly_under_them() {
    let (cfg, run) = flight(6.0, 5.0);
    let r = RenderConfig {
        size_px: 240,
        occluders: 6,
        occluder_m: 1.5,
        ..RenderConfig::default()
    };
    let mut out = std::io::Cursor::new(Vec::new());
    let summary = render_clip(&run, cfg.rate_hz, cfg.altitude_m, &r, &mut out).unwrap();
    assert!(summary.occluded > 0, "six large boards hide some drone");
    assert!(summary.occluded < 2 * 9 * summary.frames);
}
