//! The `swarmtopo` program: the command line today, the analysis server as it grows.
//!
//! This crate is glue: it parses arguments, reads and writes files, and calls
//! `swarmtopo-pipeline` (the analysis, which does no I/O) and `swarmtopo-sim` (the simulator).
#![deny(missing_docs)]

pub mod analyze;
pub mod cli;
pub mod experiments;
pub mod simulate;
