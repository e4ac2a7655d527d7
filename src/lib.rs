//! scara-mc: Monte Carlo studies of fault detection and fault-tolerant
//! control on a 3-DOF SCARA arm (see MODEL.md for every equation).
//!
//! Data flow: a study file ([`study`]) expands into flat [`sim::Instance`]s;
//! [`sim::simulate`] advances each one through the plant ([`model`]), the
//! sensor and its faults ([`faults`]), the residual generator ([`mlp`]), the
//! decision rule ([`detector`]) and the switched TDC ([`controller`]) along
//! the reference ([`trajectory`]); [`aggregate`] turns the outcomes into
//! tables.

/// The working precision of the reference path.
pub type Real = f64;

pub mod aggregate;
pub mod batch;
pub mod bench;
pub mod controller;
pub mod detector;
pub mod faults;
pub mod gpu;
pub mod inspect;
pub mod io;
pub mod layout;
pub mod mlp;
pub mod model;
pub mod output;
pub mod plots;
pub mod report;
pub mod rng;
pub mod runner;
pub mod sim;
pub mod simd;
pub mod study;
pub mod traces;
pub mod training;
pub mod trajectory;
