//! A seeded, deterministic drone-swarm simulator with a known communication graph.
//!
//! [`simulate`] flies N drones in formation slots ([`formation`]) over a logical topology
//! ([`graphs`]); manoeuvres start at an initiator and pass hop by hop over the graph with a
//! per-hop delay, each drone turning when the message reaches it ([`flight`]). The result is
//! what a sensor would see (noisy tracks, with occluded rows missing, labeled or not) and the
//! ground truth: the edges, every turn with its parent and episode, occlusions, and segments
//! when the graph changes mid-flight. The same configuration and seed give the same bytes.
#![deny(missing_docs)]

pub mod config;
pub mod flight;
pub mod formation;
pub mod graphs;
pub mod render;
pub mod rng;

pub use config::{
    DelayLaw, DelaySpec, FormationSpec, InitiatorSpec, MIN_NORMAL_DELAY_SHARE, SimConfig, SimError,
    TopologyChange, TopologySpec,
};
pub use flight::{Hop, SimRun, simulate};
pub use graphs::{EdgeListError, parse_edge_list};
pub use render::{FrameFormat, RenderConfig, RenderError, RenderSummary, render_clip};
