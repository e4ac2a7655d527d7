//! `aggregate`: the shards of a Slurm array (or any split run) merged into
//! the files one run would have written.

use super::*;
use crate::study::Stop;

/// Merges shard folders (`--shard K/N` runs of one study) into `out`: the
/// same final files one uninterrupted run writes. Refuses shards of
/// different runs, a chunk present twice, and missing chunks, naming them.
pub fn aggregate_shards(dirs: &[PathBuf], out: &Path, force: bool, progress: bool) -> anyhow::Result<RunReport> {
    let start = Instant::now();
    if dirs.is_empty() {
        bail!("aggregate needs at least one shard folder");
    }
    let canon = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
    if let Some(d) = dirs.iter().find(|d| canon(out).starts_with(canon(d))) {
        bail!(
            "--out {} is (inside) the shard folder {}: write the merged results elsewhere",
            out.display(),
            d.display()
        );
    }
    // No shard may change while it is read (a shard still running is refused).
    let _reading: Vec<FolderLock> =
        dirs.iter().map(|d| FolderLock::acquire(d, false)).collect::<anyhow::Result<_>>()?;
    let manifests: Vec<folder::Manifest> =
        dirs.iter().map(|d| folder::Manifest::load(d)).collect::<anyhow::Result<_>>()?;
    if let Some((d, _)) = dirs.iter().zip(&manifests).find(|(_, m)| m.parts_removed) {
        bail!(
            "{} holds a finished run that keeps no rows ([output] runs = false): its parts were removed once its tables were published, so it has nothing to merge (its tables are the run's)",
            d.display()
        );
    }
    let first = &manifests[0];
    for (d, m) in dirs.iter().zip(&manifests).skip(1) {
        if let Some(why) = first.mismatch(m) {
            bail!("{} and {} are not shards of one run: {why}", dirs[0].display(), d.display());
        }
    }
    let mut owner: Vec<Option<usize>> = vec![None; first.chunks as usize];
    for (i, m) in manifests.iter().enumerate() {
        for &c in &m.done {
            if !m.part(&dirs[i], c).exists() {
                bail!("{} lists chunk {c} as done but its part is missing; resume that shard", dirs[i].display());
            }
            if let Some(j) = owner[c as usize] {
                bail!(
                    "chunk {c} is in both {} (shard {}/{}) and {} (shard {}/{}): overlapping shards",
                    dirs[j].display(),
                    manifests[j].shard.0,
                    manifests[j].shard.1,
                    dirs[i].display(),
                    m.shard.0,
                    m.shard.1
                );
            }
            owner[c as usize] = Some(i);
        }
    }
    let missing: Vec<u64> = (0..first.chunks).filter(|&c| owner[c as usize].is_none()).collect();
    if !missing.is_empty() {
        let n = first.shard.1;
        let mut shards: Vec<u64> = missing.iter().map(|c| c % n + 1).collect();
        shards.sort_unstable();
        shards.dedup();
        let list: Vec<String> = missing.iter().take(10).map(|c| c.to_string()).collect();
        bail!(
            "{} of {} chunks are missing (chunks {}{}), from shard(s) {} of {n}: run or resume those shards, or name their folders",
            missing.len(),
            first.chunks,
            list.join(", "),
            if missing.len() > 10 { ", …" } else { "" },
            shards.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    let study = shards_study(dirs, &manifests)?;
    if folder::weights_sha256(&study) != first.weights_sha256 {
        bail!(
            "the weights {} loads now differ from those the shards ran with (SHA-256); restore them",
            study.path.display()
        );
    }
    io::create_dir(out)?;
    let writing = FolderLock::acquire(out, true)?;
    clear_aggregate_out(out, &study, force)?;
    let parts: Vec<folder::PartRef> = (0..first.chunks)
        .map(|c| {
            let i = owner[c as usize].expect("checked");
            manifests[i].part(&dirs[i], c)
        })
        .collect();
    // Whether OUT's study.toml is this aggregate's copy, decided once
    // (a replay's later rounds find the copy its first wrote).
    let study_copy = !out.join("study.toml").exists();
    let shards = Shards { dirs, manifests: &manifests, out, progress, study_copy };
    let mut report = match &study.stop {
        Stop::WhenAnswered { rounds } => {
            // Each round takes the folder's lock to merge, and leaves it to
            // be answered, as a run does.
            drop(writing);
            super::rounds::replay_rounds(&study, rounds, &parts, &shards)?
        }
        Stop::AtReplicates => {
            let merged = merge_parts(&study, first, &parts, &shards)?;
            drop(writing);
            merged
        }
    };
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

/// The shard folders an aggregate reads, and where it writes.
pub(super) struct Shards<'a> {
    pub(super) dirs: &'a [PathBuf],
    pub(super) manifests: &'a [folder::Manifest],
    pub(super) out: &'a Path,
    pub(super) progress: bool,
    /// Whether the study.toml in `out` is the aggregate's copy.
    pub(super) study_copy: bool,
}

/// Publishes into `out` the final files of `parts` (chunks 0, 1, … of
/// `study` as `first`, a shard's manifest, describes them), with a
/// manifest listing them in their shard folders.
pub(super) fn merge_parts(
    study: &Study,
    first: &folder::Manifest,
    parts: &[folder::PartRef],
    shards: &Shards,
) -> anyhow::Result<RunReport> {
    let Shards { dirs, manifests, out, progress, study_copy } = *shards;
    let mut merged = first.clone();
    merged.shard = (1, 1);
    merged.done = (0..first.chunks).collect();
    merged.sums = parts.iter().filter_map(|p| p.sums.clone()).collect();
    // Its parts are in the sources.
    (merged.inline, merged.inline_file, merged.alarms_inline_file) = (Vec::new(), None, None);
    merged.sources = dirs.iter().map(|d| std::path::absolute(d).unwrap_or_else(|_| d.clone())).collect();
    merged.published.clear();
    merged.study_copy = study_copy;
    merged.replaying = matches!(study.stop, Stop::WhenAnswered { .. });
    // Saved unpublished first: an aggregate killed while it publishes is
    // then known for what it is, and the next one replaces it.
    merged.save(out)?;
    write_study_copy(study, &merged, out)?;
    // Every part is checked as it is read; one that fails stops the merge
    // before anything is published, naming its shard and chunk.
    let mut publication = Publication::new();
    let written = write_results(study, parts, out, progress, None, &mut publication)
        .context("nothing was written; resume the folder named below (`scara-mc run STUDY --out DIR --resume`, with its `--shard K/N`), which computes its damaged chunks again, then aggregate again")?;
    let mut meta = run_meta(study, first, written.seconds);
    meta["backend"] = first.backend.clone().into();
    meta["adapters"] = serde_json::to_value(manifests.iter().map(|m| m.adapter.clone()).collect::<Vec<_>>())?;
    meta["shards"] = serde_json::to_value(dirs)?;
    publish_with_meta(publication, meta, out, &mut merged, "aggregate")?;
    Ok(RunReport {
        instances: study.instance_count(),
        seconds: 0.0,
        simulation_seconds: 0.0,
        summary_text: written.summary_text,
        warnings: written.warnings,
        lost_control: written.lost_control,
        note: String::new(),
    })
}

/// The study the shards ran, from the bytes that hash to their manifests'
/// SHA-256: a shard's copy (or, where the shards hold none, the file it was
/// read from), parsed with weights paths resolved beside the original study
/// file, from any working directory. A copy scara-mc wrote that was edited
/// since is refused, naming it.
pub(super) fn shards_study(dirs: &[PathBuf], manifests: &[folder::Manifest]) -> anyhow::Result<Study> {
    let first = &manifests[0];
    let mut edited = Vec::new();
    let mut found: Option<(PathBuf, Vec<u8>)> = None;
    let copies = dirs.iter().zip(manifests).map(|(d, m)| (d.join("study.toml"), m.study_copy));
    for (path, is_copy) in copies.chain([(first.study_path.clone(), false)]) {
        match io::read_input(&path, io::MAX_STUDY_BYTES) {
            Ok(bytes) if crate::checksum::sha256(&bytes) == first.study_sha256 => {
                found.get_or_insert((path, bytes));
            }
            Ok(_) if is_copy => edited.push(path.display().to_string()),
            _ => {}
        }
    }
    let good = found.as_ref().map(|(p, _)| format!(" (from {}, which matches)", p.display())).unwrap_or_default();
    if !edited.is_empty() {
        bail!(
            "{} changed since its shard ran: its SHA-256 is not the manifests' {}. aggregate merges the study the shards ran and nothing else: restore the copy{good}",
            edited.join(", "),
            first.study_sha256
        );
    }
    let Some((path, bytes)) = found else {
        bail!(
            "no copy of the study the shards ran is left: neither the shards' study.toml nor {} hashes to the manifests' SHA-256 {}",
            first.study_path.display(),
            first.study_sha256
        );
    };
    let text = String::from_utf8(bytes).with_context(|| format!("{} is not UTF-8 text", path.display()))?;
    let original = &first.study_path;
    let base_dir = original.parent().map(Path::to_path_buf).unwrap_or_default();
    let name = original.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    Study::from_text(&text, &original.display().to_string(), &base_dir, &name)
        .with_context(|| format!("loading the shards' study from {}", path.display()))
}

/// Makes `out` ready for an aggregate: empty, or holding only an aggregate
/// that was stopped while it published (replaced, said so), or, with
/// `force`, cleared of scara-mc's own files (others are kept and named).
pub(super) fn clear_aggregate_out(out: &Path, study: &Study, force: bool) -> anyhow::Result<()> {
    let contents = Contents::of(out, study)?;
    let stopped =
        contents.manifest.as_ref().is_some_and(|m| (!m.is_published() || m.replaying) && !m.sources.is_empty());
    let empty = contents.own.is_empty() && contents.foreign.is_empty() && contents.manifest.is_none();
    if !contents.foreign.is_empty() && !force {
        bail!(
            "{} holds files that are not scara-mc's ({}): choose an empty folder, or pass --force to merge beside them (they are kept)",
            out.display(),
            contents.foreign_list()
        );
    }
    if !(empty || stopped || force) {
        bail!(
            "{} is not empty; pass --force to replace what an earlier run or aggregate wrote there (nothing else is removed)",
            out.display()
        );
    }
    contents.check_study_place(out)?;
    if stopped {
        eprintln!(
            "note: {} holds an aggregate that was stopped before it finished (publishing, or replaying rounds); it is made again",
            out.display()
        );
    }
    contents.remove_own()?;
    if !contents.foreign.is_empty() {
        eprintln!("note: kept what is not scara-mc's in {}: {}", out.display(), contents.foreign_list());
    }
    Ok(())
}
