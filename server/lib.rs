//! The `swarmtopo` program: the command line and the analysis server.
//!
//! This crate is glue: it parses arguments, serves HTTP, owns every SQL statement (`store`),
//! reads and writes files, and calls
//! `swarmtopo-pipeline` (the analysis, which does no I/O) and `swarmtopo-sim` (the simulator).
#![deny(missing_docs)]

pub mod analyze;
pub mod api;
pub mod backup;
pub mod cli;
pub mod clock;
pub mod error;
pub mod experiments;
pub mod grpc;
pub mod http;
pub mod mapped;
pub mod metrics;
pub mod model;
pub mod serve;
pub mod simulate;
pub mod store;
pub mod stream;
pub mod upload;
pub mod vision;
pub mod worker;
