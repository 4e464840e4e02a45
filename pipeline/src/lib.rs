//! The swarmtopo analysis, pure and synchronous.
//!
//! This crate takes bytes or values and returns values or a typed error. It does no I/O of its
//! own: no files, no sockets, no clock, no async, no global state. The CLI, the server and the
//! simulator all call the same functions.
//!
//! Modules, in the order the data flows:
//! - [`tracks`]: the track-stream formats (CSV and NDJSON, DESIGN section 3.1) to [`tracks::Tracks`].
//! - [`truth`]: the ground-truth file `truth.json` (section 3.3), parser and writer.
//! - [`topology`]: the topology names and the exact structural class of a known graph.
//! - [`evaluate`]: scoring of turns, edges, verdicts and segments against the truth (section 6).
//!
//! Units everywhere: seconds for time, metres for positions, degrees for angles named `*_deg`.
//! Positions are in a world frame with z up.
#![deny(missing_docs)]

pub mod evaluate;
pub mod topology;
pub mod tracks;
pub mod truth;

pub use topology::{Edge, Topology};
pub use tracks::{Detections, Track, TrackInput, TrackPoint, Tracks};
pub use truth::Truth;
pub mod classify;
pub mod episodes;
pub mod graph;
pub mod metrics;
pub mod params;
pub mod resample;
pub mod smooth;
pub mod turns;
