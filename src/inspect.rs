//! The two inspection commands whose CSV contracts outside checks rely on:
//! inverse dynamics of given states, and a study's reference trajectory.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context as _, bail};

use crate::model::plant::{PlantParams, Vec3};
use crate::study::Study;

const DYNAMICS_INPUT: [&str; 9] = ["q1", "q2", "q3", "qd1", "qd2", "qd3", "qdd1", "qdd2", "qdd3"];

/// Reads IN (columns q1..qdd3, in any order, extra columns refused) and
/// writes the same columns, then tau1..tau3 (M q̈ + c + G of `plant`)
/// and M11, M12, M13, M22, M23, M33, every number in shortest round-trip form.
pub fn dynamics_csv(input: &Path, output: &Path, plant: &PlantParams) -> anyhow::Result<usize> {
    let text = crate::io::read_input_text(input, crate::io::MAX_TABLE_BYTES)
        .with_context(|| format!("reading {}", input.display()))?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else { bail!("{}: empty file, expected a header line", input.display()) };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut index = [usize::MAX; 9];
    for (i, want) in DYNAMICS_INPUT.iter().enumerate() {
        index[i] = names
            .iter()
            .position(|n| n == want)
            .with_context(|| format!("{}: header lacks column `{want}`", input.display()))?;
    }
    if let Some(extra) = names.iter().find(|n| !DYNAMICS_INPUT.contains(n)) {
        bail!("{}: unexpected column `{extra}`; the columns are {}", input.display(), DYNAMICS_INPUT.join(","));
    }
    let mut out = String::new();
    out.push_str(&DYNAMICS_INPUT.join(","));
    out.push_str(",tau1,tau2,tau3,M11,M12,M13,M22,M23,M33\n");
    let mut rows = 0;
    for (lineno, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != names.len() {
            bail!("{}: line {}: {} fields, the header has {}", input.display(), lineno + 1, fields.len(), names.len());
        }
        let mut v = [0.0; 9];
        for (i, &col) in index.iter().enumerate() {
            v[i] = fields[col].parse().with_context(|| {
                format!(
                    "{}: line {}: column `{}`: not a number: {:?}",
                    input.display(),
                    lineno + 1,
                    DYNAMICS_INPUT[i],
                    fields[col]
                )
            })?;
        }
        let q = Vec3::new(v[0], v[1], v[2]);
        let qd = Vec3::new(v[3], v[4], v[5]);
        let qdd = Vec3::new(v[6], v[7], v[8]);
        let tau = plant.inverse_dynamics(&q, &qd, &qdd, 0.0);
        let m = plant.mass_matrix(&q);
        let mass = [m.m11, m.m12, 0.0, m.m22, 0.0, m.m33];
        let all = v.iter().chain(tau.iter()).chain(mass.iter());
        let row: Vec<String> = all.map(|x| format!("{x:?}")).collect();
        writeln!(out, "{}", row.join(",")).unwrap();
        rows += 1;
    }
    crate::io::write_atomic(output, out.as_bytes())?;
    Ok(rows)
}

/// Writes the study's reference (its first cell's path), one row per control
/// step: t, q1..q3, qd1..qd3, qdd1..qdd3, X, Y, Z.
pub fn trajectory_csv(study: &Study, output: &Path) -> anyhow::Result<usize> {
    let reference = &study.context.references[0];
    let mut out = String::from("t,q1,q2,q3,qd1,qd2,qd3,qdd1,qdd2,qdd3,X,Y,Z\n");
    for (k, r) in reference.rows.iter().enumerate() {
        let t = k as f64 * reference.ts;
        let all = std::iter::once(t)
            .chain(r.q.iter().copied())
            .chain(r.qd.iter().copied())
            .chain(r.qdd.iter().copied())
            .chain(r.xyz.iter().copied());
        let row: Vec<String> = all.map(|x| format!("{x:?}")).collect();
        writeln!(out, "{}", row.join(",")).unwrap();
    }
    crate::io::write_atomic(output, out.as_bytes())?;
    Ok(reference.rows.len())
}
