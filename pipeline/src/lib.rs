//! The swarmtopo analysis, pure and synchronous.
//!
//! This crate takes bytes or values and returns values or a typed error. It does no I/O of its
//! own choosing: no sockets, no clock, no async, no global state, and no files but those its
//! caller names (a clip archive read through the handle given to [`clip::open_clip`], which
//! decompresses a tar.gz into an unnamed temporary file; an ONNX model loaded from its path). Large work is spread over
//! the cores with scoped threads, and the answer never depends on how many there are. The CLI,
//! the server and the simulator all call the same functions.
//!
//! Modules, in the order the data flows:
//! - [`tracks`]: the track-stream formats (CSV and NDJSON) to [`Tracks`]; rows without ids go
//!   through [`track`], the online tracker, and [`link`], its tracklets joined into identities.
//! - [`resample`]: each drone onto a uniform time grid, split at long gaps.
//! - [`smooth`]: CCMA, the curvature-corrected moving average.
//! - [`turns`]: major turns from the heading change over a time window.
//! - [`episodes`]: turns grouped into manoeuvres (cascades).
//! - [`graph`]: the communication graph from the cascades, with the per-hop delay;
//!   [`correlation`]: lagged heading correlation, evidence where turns are few.
//!   [`spatial`]: how far links follow distance, for the links the timing cannot see.
//! - [`metrics`]: degrees, density, clustering, betweenness, critical drones.
//! - [`classify`]: template scores and the verdict.
//! - [`segments`]: changes of topology over time.
//! - [`analysis`]: all stages in order, with progress and cancellation ([`cancel`]); [`report`]
//!   is its output.
//! - [`truth`], [`evaluate`]: the ground truth and the scores against it.
//! - [`topology`], [`params`]: topology names and exact classes; every tunable by name.
//!
//! Units everywhere: seconds for time, metres for positions, degrees for angles named `*_deg`.
//! Positions are in a world frame with z up.
#![deny(missing_docs)]

pub mod analysis;
pub mod cancel;
pub mod cascade;
pub mod classify;
pub mod clip;
pub mod correlation;
pub mod detect;
pub mod episodes;
pub mod evaluate;
pub mod graph;
pub mod link;
pub mod metrics;
#[cfg(feature = "onnx")]
pub mod onnx;
mod par;
pub mod params;
pub mod report;
pub mod resample;
pub mod segments;
pub mod smooth;
pub mod spatial;
pub mod stereo;
pub mod topology;
pub mod track;
pub mod tracks;
pub mod truth;
pub mod turns;
pub mod vision;
pub mod yolo;

pub use analysis::{AnalysisError, Stage, analyze};
pub use params::Params;
pub use report::Report;
pub use topology::{Edge, Topology};
pub use tracks::{Detections, Track, TrackInput, TrackPoint, Tracks};
pub use truth::Truth;
