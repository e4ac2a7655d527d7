//! Opening a run's output folder: fresh, resumed, or refused (a user's
//! files, another study, another writer), and the study's copy in it.

use super::*;

/// Prepares the output folder (whose lock the caller holds): a fresh
/// manifest, or (with `resume`) the folder's own after checking that it is
/// the same run and that every part it lists is sound.
pub(super) fn open_folder(study: &Study, opts: &RunOptions) -> anyhow::Result<folder::Manifest> {
    let out = &opts.out;
    let default_chunk = default_chunk(study, &opts.backend);
    let (k, n) = opts.shard;
    if n == 0 || k == 0 || k > n {
        bail!("--shard {k}/{n}: K must be in 1..=N");
    }
    if opts.chunk == Some(0) {
        bail!("--chunk must be at least 1");
    }
    let total = study.instance_count() as u64;
    let chunks = |c: u64| folder::chunk_count(&study.instance_blocks(), total, c);
    if let Some(c) = opts.chunk.filter(|&c| chunks(c) > MAX_CHUNKS) {
        bail!(
            "--chunk {c} makes {} chunks of this study's {total} instances, more than {MAX_CHUNKS} (each keeps its footers and manifest entry to the end): use --chunk {} or more, or leave it out",
            chunks(c),
            total.div_ceil(MAX_CHUNKS)
        );
    }
    let mut fresh = folder::Manifest::new(study, opts.chunk.unwrap_or(default_chunk), opts.shard, opts.backend.name());
    if let Backend::Gpu(g) = &opts.backend {
        fresh.adapter = Some(serde_json::to_value(&g.adapter)?);
    }
    if opts.resume {
        return resume_folder(study, fresh, opts);
    }
    let contents = Contents::of(out, study)?;
    if contents.manifest.is_some() && !opts.force {
        bail!(
            "{} already holds a run; pass --resume to continue it, or --force to start over (it removes scara-mc's own files there, nothing else)",
            out.display()
        );
    }
    if !contents.foreign.is_empty() && !opts.force {
        bail!(
            "{} already holds files that are not scara-mc's ({}): choose an empty folder, or pass --force to run beside them (they are kept; --force removes only scara-mc's own files)",
            out.display(),
            contents.foreign_list()
        );
    }
    contents.check_study_place(out)?;
    // What a run killed before its first manifest left (an empty parts/, a
    // temporary file) goes without --force; with it, every file of the
    // tool's, known by name and by the manifest.
    if opts.force || contents.is_empty_enough() {
        contents.remove_own()?;
    }
    if opts.force && !contents.foreign.is_empty() {
        eprintln!("note: kept what is not scara-mc's in {}: {}", out.display(), contents.foreign_list());
    }
    fresh.study_copy = contents.study != StudyFile::TheStudy;
    fresh.earlier_looks = opts.earlier_looks.clone();
    io::create_own_dir(&out.join("parts"))?;
    Ok(fresh)
}

/// The folder's own manifest, for `--resume`: the same run (study text,
/// weights, seed, version, backend, shard), every listed part checked.
pub(super) fn resume_folder(
    study: &Study,
    mut fresh: folder::Manifest,
    opts: &RunOptions,
) -> anyhow::Result<folder::Manifest> {
    let out = &opts.out;
    let (k, n) = opts.shard;
    if !out.join(folder::MANIFEST).exists() {
        bail!("{} holds no run to resume (no {}); run without --resume", out.display(), folder::MANIFEST);
    }
    let mut m = folder::Manifest::load(out)?;
    if m.parts_removed {
        bail!(
            "{} holds a finished run that keeps no rows ([output] runs = false): its parts were removed once its tables were published, so there is nothing to resume (run with --force to start over)",
            out.display()
        );
    }
    // The chunk size is the folder's; everything else must match.
    if let Some(c) = opts.chunk.filter(|&c| c != m.chunk_size) {
        eprintln!(
            "note: --chunk {c} is not used: the run in {} continues in its own chunks of {}",
            out.display(),
            m.chunk_size
        );
    }
    // The next round of a `when_answered` run continues the one before
    // it: its chunks done stay, the new replicates' chunks follow.
    if opts.extend {
        m.extend_to(&fresh).with_context(|| {
            format!(
                "cannot continue the run in {} into a round of {} instances: its {} instances are not this round's first",
                out.display(),
                fresh.instances,
                m.instances
            )
        })?;
        m.earlier_looks = opts.earlier_looks.clone();
        // Until this round publishes, the folder is unfinished: its files
        // are the round before's, which run.json no longer vouches for as
        // this run's (verify and the readers then say to resume).
        m.published.remove(folder::RUN_JSON);
    }
    fresh.chunk_size = m.chunk_size;
    fresh.chunks = m.chunks;
    if let Some(why) = m.mismatch(&fresh) {
        bail!("cannot resume the run in {}: it differs from this one in {why}", out.display());
    }
    if m.shard != opts.shard {
        bail!(
            "cannot resume the run in {}: it is shard {}/{}, this is {k}/{n} (resume it with --shard {}/{})",
            out.display(),
            m.shard.0,
            m.shard.1,
            m.shard.0,
            m.shard.1
        );
    }
    // Every listed part is checked (checksum and label) and becomes a
    // file of its own (this run writes the final files anew from the
    // parts); a part that fails, missing or damaged after a crash of
    // the machine, say, is computed again.
    io::create_own_dir(&out.join("parts"))?;
    for why in m.keep_sound_parts(out, &PartKind::of(study))? {
        eprintln!("note: computing a chunk again: {why}");
    }
    // Saved before the growing files that held the parts go.
    m.save(out)?;
    // What a killed run was writing (its final files grow under temporary names).
    folder::remove_temps(out)?;
    Ok(m)
}

/// Writes the run's copy of the study (the text parsed, hashed in the
/// manifest) where the folder has none of its own: never over the user's
/// study file, which then stands for it.
pub(super) fn write_study_copy(study: &Study, manifest: &folder::Manifest, out: &Path) -> anyhow::Result<()> {
    let path = out.join("study.toml");
    let current = io::read_input(&path, io::MAX_STUDY_BYTES).ok();
    if manifest.study_copy && current.as_deref() != Some(study.source.as_bytes()) {
        io::write_atomic(&path, study.source.as_bytes())?;
    }
    Ok(())
}
