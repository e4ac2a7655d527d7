//! What a run leaves behind, in layers (docs/ARCHITECTURE.md §2): storage
//! and statistics ([`table`], [`pages`], [`stats`]); the tables
//! ([`aggregate`]: runs.parquet's rows, [`summary`] and [`tally`]: the
//! summary and the detection table as they stream, [`detection`],
//! [`calibrate`], [`compare`], [`power`], [`traces`]); the output folder
//! ([`folder`]: its manifest and checked parts; [`finalize`]: its final
//! files, published together); figures and the HTML report ([`plots`], [`report`]), in the units of [`units`].

pub mod aggregate;
pub mod answers;
pub mod calibrate;
pub mod compare;
pub mod detection;
pub mod finalize;
pub mod folder;
pub mod ledger;
pub mod pages;
pub mod plots;
pub mod power;
pub mod report;
pub mod runs;
pub mod stats;
pub mod summary;
pub mod table;
pub mod tally;
pub mod text;
pub mod traces;
pub mod units;
pub mod warnings;
