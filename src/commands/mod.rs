//! One module per command: its arguments (`#[derive(clap::Args)]`) and the
//! function that carries it out; main.rs parses and dispatches.

pub mod aggregate;
pub mod answer;
pub mod bench;
pub mod calibrate;
pub mod compare;
pub mod inspect;
pub mod new;
pub mod plot;
pub mod report;
pub mod run;
pub mod train;
pub mod tune;
pub mod verify;

use scara_mc::results::ledger::Check;
use scara_mc::results::text;

/// The last line of a command: what to run next.
pub fn next(what: &str) {
    for line in text::wrap(&format!("next: {what}"), 6) {
        eprintln!("{line}");
    }
}

/// `--no-verify` as the readers take it.
pub fn check(no_verify: bool) -> Check {
    if no_verify { Check::Trust } else { Check::Verify }
}
