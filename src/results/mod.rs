//! What a run leaves behind: the output folder and its manifest
//! ([`folder`]), the per-instance and summary tables ([`aggregate`]), the one-pass
//! evaluation's tables ([`detection`]), the
//! statistics they use ([`stats`]), traces, figures and the HTML report.

pub mod aggregate;
pub mod calibrate;
pub mod compare;
pub mod detection;
pub mod folder;
pub mod pages;
pub mod plots;
pub mod report;
pub mod stats;
pub mod summary;
pub mod tally;
pub mod traces;
