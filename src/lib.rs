//! scara-mc: Monte Carlo studies of fault detection and fault-tolerant
//! control on a 3-DOF SCARA arm (docs/MODEL.md has every equation,
//! docs/ARCHITECTURE.md the data flow).
//!
//! A study file ([`study`]) expands into flat [`model::instance::Instance`]s;
//! an [`engine`] (the f64 reference, the f32 lanes engine or the GPU)
//! advances each one through the [`model`]: plant, sensor and faults,
//! residual generator, decision rule and switched TDC along the reference
//! path; [`results`] turns the outcomes into tables, figures and a report.
//! [`runner`] ties the three together for the command line.

/// The working precision of the reference path.
pub type Real = f64;

pub mod bench;
pub mod checksum;
pub mod engine;
pub mod error;
pub mod estimate;
pub mod inspect;
pub mod io;
pub mod model;
pub mod results;
pub mod runner;
pub mod study;
pub mod train;
pub mod tune;
