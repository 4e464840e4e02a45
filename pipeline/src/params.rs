//! Every tunable of the analysis, named, with its unit and where its default comes from.
//!
//! The CLI's `--param name=value` and the server's job `params` set these by name
//! ([`Params::set`]).

use std::fmt::Write as _;

use crate::tracks::shown;

/// The analysis parameters. [`Params::default`] is what a run uses unless told otherwise.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Params {
    /// Rate of the uniform grid tracks are resampled onto, hertz.
    pub resample_hz: f64,
    /// A gap between two observations longer than this splits a track, seconds.
    pub max_gap_s: f64,
    /// Whether tracks are smoothed with CCMA before turn detection (1 = yes, 0 = no).
    pub smooth: bool,
    /// CCMA moving-average half-width, seconds (rounded to samples of the grid).
    pub smooth_ma_s: f64,
    /// CCMA curvature-correction half-width, seconds.
    pub smooth_cc_s: f64,
    /// Heading before and after a point is measured over this span, seconds: long enough to see
    /// through a turn's rounding, short enough not to merge two turns.
    pub turn_window_s: f64,
    /// Smallest heading change that is a major turn, degrees (the paper's band: 60°–130°).
    pub turn_min_deg: f64,
    /// Largest heading change that is a major turn, degrees.
    pub turn_max_deg: f64,
    /// Below this speed a drone hovers and has no heading, metres per second.
    pub hover_speed_mps: f64,
    /// Two turns of one drone closer than this are one turn (the sharper kept), seconds.
    pub refractory_s: f64,
    /// A hidden interval up to this long still bounds a turn: the heading before and after it
    /// tell that the drone turned while unseen, seconds.
    pub censored_max_gap_s: f64,
    /// Per-hop delay, seconds; 0 estimates it from the data.
    pub delay_s: f64,
    /// Floor of the per-hop delay's spread (turn-time uncertainty), seconds.
    pub min_delay_sd_s: f64,
    /// Scale of the spatial prior as a multiple of the median nearest-neighbour distance;
    /// 0 turns the prior off.
    pub spatial_scale: f64,
    /// Dirichlet smoothing of each drone's parent distribution (pseudo-episodes per candidate).
    pub parent_smoothing: f64,
    /// Rounds of the delay estimate and attribution.
    pub em_iterations: usize,
    /// A link is kept when it carried the manoeuvre in at least this fraction of the episodes
    /// in which both of its drones turned.
    pub edge_min_rate: f64,
    /// … and at least this many episodes' worth of support.
    pub edge_min_support: f64,
    /// Stereo clips: frames spread over the clip whose per-pixel median is each camera's
    /// background.
    pub background_frames: usize,
    /// Stereo clips: smallest difference to the background that is foreground, gray levels.
    pub detect_threshold: f64,
    /// Stereo clips: smallest blob that is a drone, pixels.
    pub detect_min_area_px: usize,
    /// Stereo clips: largest row difference of a left and right detection of one drone, pixels.
    pub stereo_row_tol_px: f64,
    /// Gate of the tracker on the squared Mahalanobis distance (χ², 3 degrees of freedom; 11.34
    /// is its 99 % point).
    pub track_gate: f64,
    /// Hits that confirm a new track.
    pub track_confirm_hits: usize,
    /// A confirmed track unseen for longer than this is ended, seconds.
    pub track_coast_s: f64,
    /// Longest gap across which a lost track is joined to a later one (see [`crate::link`]),
    /// seconds.
    pub track_max_gap_s: f64,
    /// Gate of that join on the squared Mahalanobis distance of the later track's start from
    /// where the lost drone should be (χ², 3 degrees of freedom; 16.27 is its 99.9 % point).
    pub track_link_gate: f64,
    /// Drift of a lost drone's place in its formation, metres per √s.
    pub track_drift_m: f64,
    /// A track spanning less than this is dropped (a ghost of blobs merging and splitting),
    /// seconds.
    pub track_min_s: f64,
    /// Standard deviation of the tracker's white acceleration, metres per second squared.
    pub track_accel_mps2: f64,
    /// Standard deviation of detection noise assumed by the tracker, metres.
    pub track_noise_m: f64,
    /// Threshold τ on the best template's confidence; below it the verdict is `unknown`.
    pub tau: f64,
    /// Fewest episodes on each side of a reported topology change.
    pub segment_min_episodes: usize,
    /// Evidence needed for a topology change (log-likelihood ratio per link of the graph).
    pub change_threshold: f64,
    /// Most memory one analysis may plan to hold, bytes: an analysis whose estimate
    /// ([`crate::analysis::cost_of`]) is over it is refused before it starts. Set by whoever
    /// runs the analysis (the CLI's and server's `--analysis-memory-mib`), not by name.
    #[serde(skip)]
    pub memory_budget_bytes: u64,
    /// Most arithmetic one analysis may plan to do (inner-loop steps of the smoothing and the
    /// turn detector, [`crate::analysis::Cost::operations`]): the compute budget, checked like
    /// the memory one, and again on the segments resampling made.
    #[serde(skip)]
    pub work_budget_ops: u64,
    /// Most pixels a stereo clip's frames may have (the server's `--max-frame-pixels`), not set
    /// by name.
    #[serde(skip)]
    pub max_frame_pixels: u64,
}

/// Default memory budget of one analysis: 4 GiB.
pub const DEFAULT_MEMORY_BUDGET_BYTES: u64 = 4 << 30;
/// Default compute budget of one analysis: 2·10¹⁰ inner-loop steps, about a minute on one core
/// (a 200-drone, one-hour flight at 20 Hz with 2 s smoothing windows takes 3·10⁹).
pub const DEFAULT_WORK_BUDGET_OPS: u64 = 20_000_000_000;

impl Default for Params {
    fn default() -> Self {
        Params {
            resample_hz: 20.0,
            max_gap_s: 0.5,
            smooth: true,
            smooth_ma_s: 0.25,
            smooth_cc_s: 0.25,
            turn_window_s: 1.5,
            turn_min_deg: 60.0,
            turn_max_deg: 130.0,
            hover_speed_mps: 0.05,
            refractory_s: 3.0,
            censored_max_gap_s: 20.0,
            delay_s: 0.0,
            min_delay_sd_s: 0.08,
            spatial_scale: 2.0,
            parent_smoothing: 0.5,
            em_iterations: 10,
            edge_min_rate: 0.2,
            edge_min_support: 1.5,
            background_frames: 25,
            detect_threshold: 25.0,
            detect_min_area_px: 4,
            stereo_row_tol_px: 2.0,
            track_gate: 11.34,
            track_confirm_hits: 3,
            track_coast_s: 0.5,
            track_max_gap_s: 10.0,
            track_link_gate: 16.27,
            track_drift_m: 0.15,
            track_min_s: 2.0,
            track_accel_mps2: 1.0,
            track_noise_m: 0.05,
            tau: 0.5,
            segment_min_episodes: 6,
            change_threshold: 1.0,
            memory_budget_bytes: DEFAULT_MEMORY_BUDGET_BYTES,
            work_budget_ops: DEFAULT_WORK_BUDGET_OPS,
            max_frame_pixels: crate::clip::DEFAULT_MAX_FRAME_PIXELS,
        }
    }
}

/// A parameter that does not exist or a value it cannot take.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// No parameter has this name.
    #[error("unknown parameter {name:?}; known: {known}")]
    Unknown {
        /// The name given.
        name: String,
        /// Every known name, comma-separated.
        known: String,
    },
    /// The value does not parse or is out of range.
    #[error("parameter {name}: {value:?} {rule}")]
    Invalid {
        /// The parameter.
        name: String,
        /// The value given.
        value: String,
        /// What it must be.
        rule: &'static str,
    },
}

/// `(name, rule)` of every parameter, in declaration order.
const NAMES: [&str; 34] = [
    "resample_hz",
    "max_gap_s",
    "smooth",
    "smooth_ma_s",
    "smooth_cc_s",
    "turn_window_s",
    "turn_min_deg",
    "turn_max_deg",
    "hover_speed_mps",
    "refractory_s",
    "censored_max_gap_s",
    "delay_s",
    "min_delay_sd_s",
    "spatial_scale",
    "parent_smoothing",
    "em_iterations",
    "edge_min_rate",
    "edge_min_support",
    "background_frames",
    "detect_threshold",
    "detect_min_area_px",
    "stereo_row_tol_px",
    "track_gate",
    "track_confirm_hits",
    "track_coast_s",
    "track_max_gap_s",
    "track_link_gate",
    "track_drift_m",
    "track_min_s",
    "track_accel_mps2",
    "track_noise_m",
    "tau",
    "segment_min_episodes",
    "change_threshold",
];

impl Params {
    /// The names [`Params::set`] accepts.
    pub fn names() -> &'static [&'static str] {
        &NAMES
    }

    /// Sets one parameter by name from text.
    ///
    /// # Errors
    /// [`ParamError::Unknown`] for a name that is not a parameter, [`ParamError::Invalid`] for a
    /// value that does not parse or is out of range.
    pub fn set(&mut self, name: &str, value: &str) -> Result<(), ParamError> {
        let invalid = |rule: &'static str| ParamError::Invalid {
            name: shown(name),
            value: shown(value),
            rule,
        };
        let num = || -> Result<f64, ParamError> {
            value
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| invalid("is not a finite number"))
        };
        // A number that must satisfy `ok`, else the rule is named.
        let ranged = |ok: fn(f64) -> bool, rule: &'static str| {
            num().and_then(|v| if ok(v) { Ok(v) } else { Err(invalid(rule)) })
        };
        // Every parameter has a physical upper bound as well as a lower one: a value past it
        // means nothing for a drone swarm and would only cost memory or time (a smoothing
        // window of 1e9 s is an allocation of hundreds of gigabytes).
        let within = |lo_open: bool, hi: f64, rule: &'static str| {
            num().and_then(|v| {
                let lo_ok = if lo_open { v > 0.0 } else { v >= 0.0 };
                if lo_ok && v <= hi {
                    Ok(v)
                } else {
                    Err(invalid(rule))
                }
            })
        };
        let fraction = || ranged(|v| (0.0..=1.0).contains(&v), "must be between 0 and 1");
        let angle = || {
            ranged(
                |v| (0.0..=180.0).contains(&v),
                "must be between 0 and 180 degrees",
            )
        };
        let count = |lo: usize, hi: usize, rule: &'static str| {
            value
                .trim()
                .parse::<usize>()
                .ok()
                .filter(|v| (lo..=hi).contains(v))
                .ok_or_else(|| invalid(rule))
        };
        match name {
            "resample_hz" => self.resample_hz = within(true, 1000.0, "must be in (0, 1000] hertz")?,
            "max_gap_s" => self.max_gap_s = within(true, 60.0, "must be in (0, 60] seconds")?,
            "smooth" => {
                self.smooth = match value.trim() {
                    "1" | "true" | "yes" | "on" => true,
                    "0" | "false" | "no" | "off" => false,
                    _ => return Err(invalid("must be 1 or 0")),
                }
            }
            "smooth_ma_s" => self.smooth_ma_s = within(true, 10.0, "must be in (0, 10] seconds")?,
            "smooth_cc_s" => self.smooth_cc_s = within(false, 10.0, "must be in [0, 10] seconds")?,
            "turn_window_s" => {
                self.turn_window_s = within(true, 30.0, "must be in (0, 30] seconds")?
            }
            "turn_min_deg" => self.turn_min_deg = angle()?,
            "turn_max_deg" => self.turn_max_deg = angle()?,
            "hover_speed_mps" => {
                self.hover_speed_mps = within(false, 100.0, "must be in [0, 100] m/s")?
            }
            "refractory_s" => {
                self.refractory_s = within(false, 600.0, "must be in [0, 600] seconds")?
            }
            "censored_max_gap_s" => {
                self.censored_max_gap_s = within(false, 600.0, "must be in [0, 600] seconds")?
            }
            "delay_s" => self.delay_s = within(false, 60.0, "must be in [0, 60] seconds")?,
            "min_delay_sd_s" => {
                self.min_delay_sd_s = within(true, 60.0, "must be in (0, 60] seconds")?
            }
            "spatial_scale" => self.spatial_scale = within(false, 100.0, "must be in [0, 100]")?,
            "parent_smoothing" => {
                self.parent_smoothing = within(true, 1000.0, "must be in (0, 1000]")?
            }
            "em_iterations" => {
                self.em_iterations = count(0, 100, "must be a whole number from 0 to 100")?
            }
            "edge_min_rate" => self.edge_min_rate = fraction()?,
            "edge_min_support" => {
                self.edge_min_support = within(false, 10000.0, "must be in [0, 10000]")?
            }
            "background_frames" => {
                self.background_frames = count(1, 1000, "must be a whole number from 1 to 1000")?
            }
            "detect_threshold" => {
                self.detect_threshold = within(true, 255.0, "must be in (0, 255] gray levels")?
            }
            "detect_min_area_px" => {
                self.detect_min_area_px =
                    count(1, 1_000_000, "must be a whole number from 1 to 1000000")?
            }
            "stereo_row_tol_px" => {
                self.stereo_row_tol_px = within(true, 1000.0, "must be in (0, 1000] pixels")?
            }
            "track_gate" => self.track_gate = within(true, 1e6, "must be in (0, 1e6]")?,
            "track_confirm_hits" => {
                self.track_confirm_hits = count(1, 1000, "must be a whole number from 1 to 1000")?
            }
            "track_coast_s" => {
                self.track_coast_s = within(false, 600.0, "must be in [0, 600] seconds")?
            }
            "track_max_gap_s" => {
                self.track_max_gap_s = within(false, 3600.0, "must be in [0, 3600] seconds")?
            }
            "track_link_gate" => self.track_link_gate = within(true, 1e6, "must be in (0, 1e6]")?,
            "track_drift_m" => {
                self.track_drift_m = within(true, 100.0, "must be in (0, 100] metres per √s")?
            }
            "track_min_s" => {
                self.track_min_s = within(false, 3600.0, "must be in [0, 3600] seconds")?
            }
            "track_accel_mps2" => {
                self.track_accel_mps2 = within(true, 1000.0, "must be in (0, 1000] m/s²")?
            }
            "track_noise_m" => {
                self.track_noise_m = within(true, 100.0, "must be in (0, 100] metres")?
            }
            "tau" => self.tau = fraction()?,
            "segment_min_episodes" => {
                self.segment_min_episodes =
                    count(1, 10_000, "must be a whole number from 1 to 10000")?
            }
            "change_threshold" => {
                self.change_threshold = within(false, 1e6, "must be in [0, 1e6]")?
            }
            _ => {
                return Err(ParamError::Unknown {
                    name: shown(name),
                    known: NAMES.join(", "),
                });
            }
        }
        if self.turn_max_deg < self.turn_min_deg {
            return Err(invalid("leaves turn_max_deg below turn_min_deg"));
        }
        Ok(())
    }

    /// Sets parameters from `name=value` pairs.
    ///
    /// # Errors
    /// As [`Params::set`], or [`ParamError::Invalid`] for a pair without `=`.
    pub fn apply<'a>(
        &mut self,
        pairs: impl IntoIterator<Item = &'a str>,
    ) -> Result<(), ParamError> {
        for pair in pairs {
            let (name, value) = pair.split_once('=').ok_or_else(|| ParamError::Invalid {
                name: shown(pair),
                value: String::new(),
                rule: "must be written name=value",
            })?;
            self.set(name.trim(), value)?;
        }
        Ok(())
    }

    /// Every parameter as `name = value`, one per line.
    pub fn describe(&self) -> String {
        let json = serde_json::to_value(self).unwrap_or_default();
        let mut out = String::new();
        for name in NAMES {
            let _ = writeln!(out, "{name} = {}", json[name]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_can_be_set_and_is_serialised() {
        let json = serde_json::to_value(Params::default()).unwrap();
        assert_eq!(json.as_object().unwrap().len(), NAMES.len());
        for name in NAMES {
            assert!(json.get(name).is_some(), "{name} is a field");
            let mut p = Params::default();
            let value = if name == "smooth" {
                "0".to_string()
            } else {
                json[name].to_string()
            };
            p.set(name, &value)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }

    #[test]
    fn bad_names_and_values_are_refused() {
        let mut p = Params::default();
        assert!(matches!(
            p.set("nope", "1"),
            Err(ParamError::Unknown { .. })
        ));
        assert!(matches!(p.set("tau", "2"), Err(ParamError::Invalid { .. })));
        assert!(matches!(
            p.set("resample_hz", "abc"),
            Err(ParamError::Invalid { .. })
        ));
        assert!(matches!(
            p.set("resample_hz", "NaN"),
            Err(ParamError::Invalid { .. })
        ));
        assert!(matches!(p.apply(["tau"]), Err(ParamError::Invalid { .. })));
        // Values that parse but mean nothing physical would only cost memory or time.
        for (name, value) in [
            ("smooth_ma_s", "1e9"),
            ("smooth_cc_s", "1e9"),
            ("resample_hz", "1e9"),
            ("em_iterations", "1000000000000000000"),
            ("turn_window_s", "1e6"),
            ("background_frames", "0"),
            ("segment_min_episodes", "1e9"),
        ] {
            let e = p.set(name, value).unwrap_err();
            assert!(e.to_string().contains(name), "{e}");
        }
        assert_eq!(
            Params::default(),
            {
                let mut q = Params::default();
                let _ = q.set("smooth_ma_s", "1e9");
                q
            },
            "a refused value leaves the parameters as they were"
        );
        p.apply(["tau=0.7", " delay_s = 1.5"]).unwrap();
        assert_eq!((p.tau, p.delay_s), (0.7, 1.5));
        assert!(p.describe().contains("tau = 0.7"));
    }
}
