//! A run and its answers, and `[study] stop = "when_answered"`
//! (docs/MODEL.md §9.6): the study run in rounds, round k its first b_k
//! replicates per cell, until every question's decisions are settled on
//! anytime-valid sequences, or the last round, `replicates`, has run. A
//! round is a run of the study cut to b_k ([`Study::round`]): its runs are
//! the full study's first ones (so the looks are nested, as the sequences
//! need), and its tables are the fixed run's of b_k replicates. A round
//! continues the one before it in the same folder: its instances are the
//! earlier rounds' followed by its new replicates, so only those are
//! simulated and the rounds cost the stopping round's b_k replicates.
//! `rounds.json` records every look; each round's manifest keeps the looks
//! before it, so that a resumed run's record has them too.

use super::shards::{Shards, merge_parts};
use super::*;
use crate::results::answers::{self, Answer};
use crate::results::calibrate;
use crate::results::folder::ROUNDS;
use crate::results::ledger::{Check, Inputs};
use crate::study::Stop;

/// A finished run with its answers.
pub struct Answered {
    pub report: RunReport,
    /// The answers, or why the questions were not answered.
    pub answers: anyhow::Result<Vec<Answer>>,
    /// What was not written, in words (calibration.csv's failure).
    pub notes: Vec<String>,
}

/// Runs the study into `opts.out`, writes calibration.csv for its
/// `[evaluate]` targets (what a later study's `lambda = { calibration = ...
/// }` reads) and answers its questions. A shard answers nothing.
pub fn run_and_answer(study: &Study, opts: &RunOptions) -> anyhow::Result<Answered> {
    let report = run_study(study, opts)?;
    if opts.shard.1 > 1 {
        return Ok(Answered { report, answers: Ok(Vec::new()), notes: Vec::new() });
    }
    Ok(answer_run(study, report, &opts.out, "run"))
}

/// The answers to a finished run's questions, written into `out` by the
/// command `by`, and calibration.csv for its `[evaluate]` targets.
fn answer_run(study: &Study, report: RunReport, out: &Path, by: &str) -> Answered {
    let mut answered = Answered { report, answers: Ok(Vec::new()), notes: Vec::new() };
    if !study.targets.is_empty()
        && let Err(e) = calibrate::calibrate_with(out, &study.targets, answers::CONFIDENCE, Check::Verify, by)
    {
        answered.notes.push(format!("note: no calibration.csv written: {e:#}"));
    }
    answered.answers = answers::answer_with(out, &study.questions(), Check::Verify, by);
    answered
}

/// One look of a `when_answered` run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Look {
    /// Replicates per cell run at this look.
    pub replicates: u32,
    /// Decisions settled, of how many, over every question.
    pub settled: usize,
    pub decisions: usize,
    /// The unsettled ones in words, `question: decision`.
    pub open: Vec<String>,
    /// The settled ones by name, `question: decision`.
    #[serde(default)]
    pub settled_decisions: Vec<String>,
    /// The replicates per cell at which every decision would be settled
    /// if the rates seen held (the largest need among them); None where
    /// some would not be at any.
    pub expected_replicates: Option<f64>,
    /// The round's run and answers, s, and of them the simulation's.
    pub seconds: f64,
    #[serde(default)]
    pub simulation_seconds: f64,
    /// The replicates per cell this look's round simulated in this
    /// invocation: its new ones (all of them where it started from
    /// nothing; fewer where it continued after an interrupt).
    #[serde(default)]
    pub simulated_replicates: u32,
}

impl Look {
    /// What the round from `from` to `to` replicates per cell takes at
    /// this look's pace: its simulation in proportion to its new
    /// replicates, the rest of its cost (starting, writing, answering)
    /// once per round, as this one's.
    pub fn round_seconds(&self, from: u32, to: u32) -> f64 {
        let sim = self.simulation_seconds.min(self.seconds);
        (self.seconds - sim) + sim * (to - from) as f64 / self.simulated_replicates.max(1) as f64
    }
}

/// Runs the study to its stop: once for `at_replicates`, round by round
/// for `when_answered` (each look handed to `said` as it is made). Returns
/// the last round's run and every look.
pub fn run_to_stop(
    study: &Study,
    opts: &RunOptions,
    mut said: impl FnMut(&Look),
) -> anyhow::Result<(Answered, Vec<Look>)> {
    let Stop::WhenAnswered { rounds } = &study.stop else {
        return Ok((run_and_answer(study, opts)?, Vec::new()));
    };
    // A study that keeps no rows removes its parts once the run has
    // stopped: a resume of such a folder runs its last round again.
    let again = opts.resume && folder::Manifest::load(&opts.out).is_ok_and(|m| m.parts_removed);
    // Every round in the chunks the whole study would take (a round's are
    // the next one's first), so the last stays within the chunk limit.
    let chunk = opts.chunk.or_else(|| (!opts.resume || again).then(|| default_chunk(study, &opts.backend)));
    if opts.shard.1 > 1 {
        // A shard runs its chunks of the whole study in its rounds' order;
        // `aggregate` replays the rounds from the parts.
        let whole = study.round(study.replicates);
        return Ok((run_and_answer(&whole, &RunOptions { chunk, ..opts.clone() })?, Vec::new()));
    }
    let (first, mut looks) = if opts.resume { resumed_round(study, &opts.out, rounds)? } else { (0, Vec::new()) };
    for (k, &b) in rounds.iter().enumerate().skip(first) {
        let t = Instant::now();
        // A resume continues its round; each round after continues the one before it.
        let extend = k > first;
        let resume = (opts.resume && k == first && !again) || extend;
        let earlier_looks = looks.iter().map(serde_json::to_value).collect::<Result<_, _>>()?;
        let force = !resume && (opts.force || again);
        // The replicates to the most, over this round's.
        let rounds_scale = (k == first && !resume).then_some(study.replicates as f64 / b as f64);
        let round_opts =
            RunOptions { resume, force, extend, chunk, keep_parts: true, earlier_looks, rounds_scale, ..opts.clone() };
        let answered = run_and_answer(&study.round(b), &round_opts)?;
        let simulated = (answered.report.instances / study.cells.len().max(1)) as u32;
        let look = look_at(&answered, b, simulated, t.elapsed().as_secs_f64())?;
        said(&look);
        let done = look.settled == look.decisions || k + 1 == rounds.len();
        looks.push(look);
        if done {
            write_looks(study, &opts.out, rounds, opts.resume.then_some(first + 1), &looks, (0, "run"))?;
            if !study.write_runs() {
                // The parts the next round would have continued from go now.
                let mut m = folder::Manifest::load(&opts.out)?;
                super::pipeline::remove_state_parts(&study.round(b), &opts.out, &mut m)?;
            }
            return Ok((answered, looks));
        }
    }
    unreachable!("the last round is `replicates`, and it ends the run")
}

/// `aggregate` of the shards of a `when_answered` run (each ran its chunks
/// of the whole study in its rounds' order): the rounds replayed from the
/// parts, round k being the first chunks, those of its replicates, merged,
/// answered and looked at as the single run does, to the same stop and the
/// same tables. The chunks past the stop are counted as unused.
pub(super) fn replay_rounds(
    study: &Study,
    rounds: &[u32],
    parts: &[folder::PartRef],
    shards: &Shards,
) -> anyhow::Result<RunReport> {
    let first = &shards.manifests[0];
    let cut = |b: u32| folder::Manifest::new(&study.round(b), first.chunk_size, (1, 1), &first.backend);
    let whole = cut(study.replicates);
    if (whole.chunks, &whole.blocks) != (first.chunks, &first.blocks) {
        bail!(
            "the shards hold {} chunks in blocks ending at {:?}, not this study's rounds in chunks of {} ({} chunks in blocks ending at {:?}): run the shards again",
            first.chunks,
            first.blocks,
            first.chunk_size,
            whole.chunks,
            whole.blocks
        );
    }
    let (mut looks, mut before) = (Vec::new(), 0);
    for (k, &b) in rounds.iter().enumerate() {
        let t = Instant::now();
        let round = study.round(b);
        let mut m = first.clone();
        let c = cut(b);
        (m.instances, m.blocks, m.chunks) = (c.instances, c.blocks, c.chunks);
        let writing = FolderLock::acquire(shards.out, true)?;
        let report = merge_parts(&round, &m, &parts[..m.chunks as usize], shards)?;
        drop(writing);
        let answered = answer_run(&round, report, shards.out, "aggregate");
        // The replicates the round adds, as the single run simulated them.
        let look = look_at(&answered, b, b - before, t.elapsed().as_secs_f64())?;
        before = b;
        let done = look.settled == look.decisions || k + 1 == rounds.len();
        looks.push(look);
        if done {
            let unused = first.chunks - m.chunks;
            write_looks(study, shards.out, rounds, None, &looks, (unused, "aggregate"))?;
            let mut m = folder::Manifest::load(shards.out)?;
            m.replaying = false;
            m.save(shards.out)?;
            let mut report = answered.report;
            let notes: String = answered.notes.iter().map(|n| format!("{n}\n")).collect();
            report.note = notes
                + &format!(
                    "stopped at {b} of at most {} replicates per cell after {} rounds, as the single run would{} (rounds.json)",
                    study.replicates,
                    looks.len(),
                    if unused > 0 {
                        format!("; {unused} of the shards' {} chunks were not needed", first.chunks)
                    } else {
                        String::new()
                    }
                );
            return Ok(report);
        }
    }
    unreachable!("the last round is `replicates`, and it ends the replay")
}

/// The round the run in `out` is of (its manifest's instances, cells ×
/// b_k), for a resume to continue, and the looks before it.
fn resumed_round(study: &Study, out: &Path, rounds: &[u32]) -> anyhow::Result<(usize, Vec<Look>)> {
    let m = folder::Manifest::load(out).with_context(|| format!("{} holds no run to resume", out.display()))?;
    let cells = study.cells.len() as u64;
    let k = rounds.iter().position(|&b| b as u64 * cells == m.instances).with_context(|| {
        format!(
            "cannot resume the run in {}: its {} instances are no round of this study ({cells} cells × {rounds:?} replicates)",
            out.display(),
            m.instances
        )
    })?;
    let looks: Vec<Look> = m.earlier_looks.into_iter().map(serde_json::from_value).collect::<Result<_, _>>()?;
    if looks.len() != k || looks.iter().zip(rounds).any(|(l, &b)| l.replicates != b) {
        bail!(
            "cannot resume the run in {}: its manifest keeps {} looks before round {} of {rounds:?}",
            out.display(),
            looks.len(),
            k + 1
        );
    }
    Ok((k, looks))
}

/// The look after a round: its answers' decisions, counted over every
/// question. A round whose questions were not answered cannot be looked at.
fn look_at(answered: &Answered, replicates: u32, simulated_replicates: u32, seconds: f64) -> anyhow::Result<Look> {
    let answers = match &answered.answers {
        Ok(a) => a,
        Err(e) => bail!("round of {replicates} replicates: its questions were not answered, so it cannot stop: {e:#}"),
    };
    let mut look = Look {
        replicates,
        settled: 0,
        decisions: 0,
        open: Vec::new(),
        settled_decisions: Vec::new(),
        expected_replicates: Some(1.0),
        seconds,
        simulation_seconds: answered.report.simulation_seconds,
        simulated_replicates,
    };
    for a in answers {
        let Some(d) = &a.decisions else { continue };
        look.settled += d.settled;
        look.decisions += d.total;
        look.settled_decisions.extend(d.named.iter().filter(|n| n.1).map(|(n, _)| format!("{}: {n}", a.name)));
        for o in &d.open {
            look.open.push(format!("{}: {}", a.name, o.what));
            look.expected_replicates = look.expected_replicates.zip(o.scale).map(|(a, b)| a.max(b));
        }
    }
    look.expected_replicates = look.expected_replicates.map(|m| (m * replicates as f64).ceil());
    Ok(look)
}

/// Every decision of the last look with the replicates per cell of the
/// look from which on it stayed settled; the open ones (in words, with
/// what they need, as in `open`) with null: the round each decision
/// settled at.
fn settled_at(looks: &[Look]) -> Vec<serde_json::Value> {
    let last = looks.last().expect("a look");
    let settled = last.settled_decisions.iter().map(|d| {
        let from = looks.iter().rposition(|l| !l.settled_decisions.contains(d)).map_or(0, |i| i + 1);
        serde_json::json!({ "decision": d, "settled_at_replicates": looks[from].replicates })
    });
    let open = last.open.iter().map(|o| serde_json::json!({ "decision": o, "settled_at_replicates": null }));
    settled.chain(open).collect()
}

/// Writes rounds.json, recorded in the folder's ledger as the command `by`
/// wrote it (with the chunks an aggregate's shards ran past the stop).
fn write_looks(
    study: &Study,
    out: &Path,
    rounds: &[u32],
    resumed_at: Option<usize>,
    looks: &[Look],
    (unused_chunks, by): (u64, &str),
) -> anyhow::Result<()> {
    let last = looks.last().expect("a look");
    let record = serde_json::json!({
        "stop": "when_answered",
        "max_replicates": study.replicates,
        "rounds": rounds,
        "stopped_at_replicates": last.replicates,
        "all_settled": last.settled == last.decisions,
        "unused_rounds": &rounds[looks.len()..],
        // Each round continues the one before it: the stopping round's.
        "replicates_run": last.replicates,
        // The round a resumed run continued (1-based; null for a run that
        // was not resumed): the looks before it are from before the
        // interrupt, kept in the round's manifest.
        "resumed_at_round": resumed_at,
        // For an `aggregate` of shards: the chunks they ran past the stop.
        "unused_chunks": unused_chunks,
        "decisions": settled_at(looks),
        "looks": looks,
    });
    let path = out.join(ROUNDS);
    io::write_atomic(&path, format!("{}\n", serde_json::to_string_pretty(&record)?).as_bytes())?;
    Inputs::open(out, &[], Check::Verify)?.record(&[path], by)
}
