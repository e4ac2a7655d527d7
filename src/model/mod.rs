//! The model every engine computes (docs/MODEL.md): the plant, the
//! reference path, faults and the sensor, the switched TDC, the MLPs, the
//! decision rules and their one-pass evaluation, the counter-based random numbers, and the flat
//! [`instance::Instance`] / [`instance::Outcome`] types every engine shares.

use crate::Real;

pub mod controller;
pub mod detector;
pub mod evaluate;
pub mod faults;
pub mod instance;
pub mod mlp;
pub mod plant;
pub mod rng;
pub mod stages;
pub mod trajectory;

/// The control period t_s, s (docs/MODEL.md §2).
pub const CONTROL_PERIOD: Real = 0.01;
