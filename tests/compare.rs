//! `scara-mc compare` and its statistics, held to scipy's (1.17) values on
//! fixed vectors computed with it (`ttest_rel(d, zeros)`, its
//! `confidence_interval(0.95)`, `wilcoxon(d)`, `binomtest(b, b + c, 0.5)`),
//! and to a direct pairing of runs.parquet.

use scara_mc::engine::{Backend, Engine};
use scara_mc::results::compare::{Filter, compare};
use scara_mc::results::stats::{mcnemar_exact, paired_t, wilcoxon_p};
use scara_mc::runner::{RunOptions, run_study};
use scara_mc::study::Study;

use crate::{repo, scratch};

/// A vector d_i = ((i·mul) mod m)/div − off, i < n, and what scipy gives for it.
struct Scipy {
    name: &'static str,
    n: u64,
    mul: u64,
    m: u64,
    div: f64,
    off: f64,
    /// `ttest_rel(d, zeros)`: statistic, p-value, 95 % interval.
    t: f64,
    p_t: f64,
    lo: f64,
    hi: f64,
    /// `wilcoxon(d).pvalue`.
    p_w: f64,
}

/// The four branches of scipy's default Wilcoxon: the normal approximation
/// above 50; exact without ties or zeros; sign-flip permutation up to 13
/// with ties or zeros; the normal approximation otherwise.
const SCIPY: [Scipy; 4] = [
    Scipy {
        name: "asym60",
        n: 60,
        mul: 37,
        m: 101,
        div: 7.0,
        off: 7.0,
        t: 0.13614963750849332,
        p_t: 0.892166481527208,
        lo: -1.010971300469497,
        hi: 1.1585903480885449,
        p_w: 0.853284956867773,
    },
    Scipy {
        name: "exact20",
        n: 20,
        mul: 37,
        m: 101,
        div: 7.0,
        off: 6.05,
        t: 0.8849390948237236,
        p_t: 0.38725175291721226,
        lo: -1.1993920654949823,
        hi: 2.9565349226378395,
        p_w: 0.40909767150878906,
    },
    Scipy {
        name: "perm10",
        n: 10,
        mul: 3,
        m: 7,
        div: 2.0,
        off: 1.0,
        t: 1.3987572123604708,
        p_t: 0.19538901886445115,
        lo: -0.3086310986667603,
        hi: 1.3086310986667602,
        p_w: 0.2421875,
    },
    Scipy {
        name: "ties30",
        n: 30,
        mul: 5,
        m: 11,
        div: 4.0,
        off: 1.25,
        t: 0.05593486031585598,
        p_t: 0.9557773027359382,
        lo: -0.29637075021784115,
        hi: 0.31303741688450787,
        p_w: 0.9230806862457587,
    },
];

fn close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() <= 1e-9 * b.abs().max(1e-3), "{what}: {a} vs scipy {b}");
}

#[test]
fn paired_statistics_match_scipy() {
    for Scipy { name, n, mul, m, div, off, t, p_t, lo, hi, p_w } in SCIPY {
        let d: Vec<f64> = (0..n).map(|i| ((i * mul) % m) as f64 / div - off).collect();
        let r = paired_t(&d, 0.95).unwrap();
        close(r.t, t, &format!("{name} t"));
        close(r.p, p_t, &format!("{name} p"));
        close(r.lo, lo, &format!("{name} ci lo"));
        close(r.hi, hi, &format!("{name} ci hi"));
        close(wilcoxon_p(&d).unwrap(), p_w, &format!("{name} wilcoxon"));
    }
    for (b, c, p) in [(3, 11, 0.057373046875), (10, 10, 1.0), (0, 5, 0.0625), (40, 25, 0.08168153394154003)] {
        close(mcnemar_exact(b, c), p, &format!("McNemar {b}/{c}"));
    }
}

const STUDY: &str = r#"
[study]
seed = 9
replicates = 24
episode = 4.0
[noise]
sigma = 1e-6
[residual]
weights = "builtin:increment"
[detector]
h = 1
lambda = 6.0
[fault]
type = "bias"
joints = { one_of = [1, 2] }
magnitude = { log_uniform = [1e-3, 1e-2] }
onset = { uniform = [1.5, 2.5] }
[[case]]
name = "never"
controller.switching = "never"
[[case]]
name = "oracle"
controller.switching = "oracle"
[sweep]
controller.k2 = [3.0, 10.0]
"#;

#[test]
fn compare_pairs_replicates_and_agrees_with_a_direct_pairing() {
    let study = Study::from_text(STUDY, "cmp.toml", &repo().join("studies"), "cmp").unwrap();
    let dir = scratch("compare");
    std::fs::write(dir.join("cmp.toml"), STUDY).unwrap();
    let study = Study { path: dir.join("cmp.toml"), ..study };
    let out = dir.join("out");
    run_study(&study, &RunOptions { threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), out.clone()) })
        .unwrap();
    let by = vec!["controller.k2".to_string()];
    let cols = vec!["rms_err_post_xyz".to_string(), "detected".to_string()];
    let rows = compare(&out, &"case=never".parse().unwrap(), &"case=oracle".parse().unwrap(), &by, &cols).unwrap();
    assert_eq!(rows.len(), 4, "two columns × two K2 groups");
    // The same pairs, formed by hand from runs.parquet.
    let runs = scara_mc::results::table::read_parquet(&out.join("runs.parquet")).unwrap();
    let err = scara_mc::results::table::f64_column(&runs, "rms_err_post_xyz").unwrap();
    let k2 = scara_mc::results::table::f64_column(&runs, "controller.k2").unwrap();
    let case: Vec<String> =
        runs.column("case").unwrap().str().unwrap().iter().map(|s| s.unwrap().to_string()).collect();
    let rep = scara_mc::results::table::f64_column(&runs, "replicate").unwrap();
    for r in rows.iter().filter(|r| r.column == "rms_err_post_xyz") {
        let g: f64 = r.by[0].parse().unwrap();
        let mut d = Vec::new();
        for i in 0..runs.height() {
            if case[i] == "never" && k2[i] == Some(g) {
                let j =
                    (0..runs.height()).find(|&j| case[j] == "oracle" && k2[j] == Some(g) && rep[j] == rep[i]).unwrap();
                d.push(err[j].unwrap() - err[i].unwrap());
            }
        }
        assert_eq!(r.n_pairs, study.replicates as usize);
        assert_eq!(r.n_pairs + r.n_dropped, d.len());
        close(r.mean_diff.unwrap(), d.iter().sum::<f64>() / d.len() as f64, "mean difference");
        let (lo, hi) = (r.mean_diff_lo.unwrap(), r.mean_diff_hi.unwrap());
        assert!(lo < r.mean_diff.unwrap() && r.mean_diff.unwrap() < hi);
        assert!(r.boot_lo.unwrap() <= r.mean_diff.unwrap() && r.mean_diff.unwrap() <= r.boot_hi.unwrap());
        let share = |keep: fn(f64) -> bool| d.iter().filter(|&&x| keep(x)).count() as f64 / d.len() as f64;
        assert_eq!(r.frac_b_lower, Some(share(|x| x < 0.0)));
        assert_eq!(r.frac_equal, Some(share(|x| x == 0.0)));
        // No stated range for a continuous column: no confidence sequence.
        assert_eq!((r.mean_diff_cs_lo, r.sign_settled), (None, None));
    }
    // Neither side can alarm differently (the oracle does not touch the detector
    // before its first alarm, and a bias of ≥ 1e-3 rad alarms on k_f): no discordant pair.
    // Every pair ties, and the tie is counted as such, not as "B not lower".
    for r in rows.iter().filter(|r| r.column == "detected") {
        assert_eq!((r.mean_diff, r.p_mcnemar), (Some(0.0), Some(1.0)));
        assert_eq!((r.frac_b_lower, r.frac_equal), (Some(0.0), Some(1.0)));
        // A boolean's B − A lies in [−1, 1]: its sequence around 0, the sign not settled.
        let cs = scara_mc::results::stats::normal_mixture_cs(0.0, r.n_pairs as u64, 2.0, 0.95, 1000);
        assert_eq!((r.mean_diff_cs_lo, r.mean_diff_cs_hi, r.sign_settled), (Some(cs.0), Some(cs.1), Some(false)));
        assert!(cs.0 < 0.0 && cs.1 > 0.0);
    }
    // Printed in the column's unit, with the ties.
    let (a, b) = ("case=never".parse().unwrap(), "case=oracle".parse().unwrap());
    let text = scara_mc::results::compare::format_rows(&rows, &a, &b, &by, None);
    assert!(text.contains("rms_err_post_xyz mm"), "{text}");
    // The groups' field is named, each group counted by its interval, and no line passes the width.
    assert!(text.contains("by controller.k2"), "{text}");
    assert!(text.contains("detected: B − A below 0 in 0 of 2 groups, above 0 in 0"), "{text}");
    assert!(text.lines().all(|l| l.chars().count() <= scara_mc::results::text::WIDTH), "{text}");
    let csv = std::fs::read_to_string(out.join("compare.csv")).unwrap();
    assert!(
        csv.starts_with(
            "a,b,controller.k2,column,n_pairs,n_dropped,n_dropped_a,n_dropped_b,n_diverged,mean_diff,mean_diff_lo,mean_diff_hi"
        ),
        "{csv}"
    );
    // power.csv keeps the two cases apart (they differ only in
    // controller.switching, which is not swept): each (case, K2) holds its 24 runs.
    let power = scara_mc::results::power::power_table(&out).unwrap().unwrap();
    let p_case: Vec<String> =
        power.column("case").unwrap().str().unwrap().iter().map(|s| s.unwrap().to_string()).collect();
    let p_k2 = scara_mc::results::table::f64_column(&power, "controller.k2").unwrap();
    let n = scara_mc::results::table::f64_column(&power, "n_runs").unwrap();
    for case in ["never", "oracle"] {
        for g in [3.0, 10.0] {
            let runs: f64 =
                (0..power.height()).filter(|&i| p_case[i] == case && p_k2[i] == Some(g)).map(|i| n[i].unwrap()).sum();
            assert_eq!(runs, 24.0, "case {case}, K2 = {g}");
        }
    }
    // Bad requests are refused with a reason.
    let err = compare(&out, &"case=never".parse().unwrap(), &"case=never".parse().unwrap(), &by, &cols).unwrap_err();
    assert!(err.to_string().contains("disjoint"), "{err}");
    let err = compare(&out, &"case=never".parse().unwrap(), &"case=oracle".parse().unwrap(), &[], &cols).unwrap_err();
    assert!(err.to_string().contains("two runs of one replicate"), "{err}");
    assert!("case".parse::<Filter>().is_err());
    // A side that matches nothing is named, with the values its field takes.
    let err = compare(&out, &"case=never".parse().unwrap(), &"case=orcale".parse().unwrap(), &by, &cols).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("--b case=orcale") && msg.contains("never, oracle"), "{msg}");
    // An unknown column lists those that exist.
    let err = compare(&out, &"case=never".parse().unwrap(), &"case=oracle".parse().unwrap(), &by, &["rms_err".into()])
        .unwrap_err();
    assert!(err.to_string().contains("no column `rms_err`; it has: index"), "{err}");
    // Independent cells met different draws: nothing pairs, and compare says so.
    let text = STUDY.replace("replicates = 24", "replicates = 24\ncommon_random_numbers = false");
    std::fs::write(dir.join("indep.toml"), &text).unwrap();
    let indep = Study::load(&dir.join("indep.toml")).unwrap();
    let out2 = dir.join("indep");
    run_study(&indep, &RunOptions { threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), out2.clone()) })
        .unwrap();
    let err = compare(&out2, &"case=never".parse().unwrap(), &"case=oracle".parse().unwrap(), &by, &cols).unwrap_err();
    assert!(err.to_string().contains("common_random_numbers = false"), "{err}");
}

/// The summary's intervals against scipy's `beta.ppf` (Clopper–Pearson) and
/// `chi2.ppf` (Garwood) at 95 %.
#[test]
fn rate_and_proportion_intervals_match_scipy() {
    use scara_mc::results::stats::{clopper_pearson, garwood};
    let cp = [
        (0.0, 10.0, 0.0, 0.3084971078187607),
        (5.0, 10.0, 0.18708602844739855, 0.8129139715526015),
        (3.0, 1000.0, 0.0006190999316495715, 0.008742023238478303),
        (997.0, 1000.0, 0.9912579767615217, 0.9993809000683505),
        (10.0, 10.0, 0.6915028921812392, 1.0),
    ];
    for (x, n, lo, hi) in cp {
        let (a, b) = clopper_pearson(x, n, 0.95);
        close(a, lo, &format!("CP {x}/{n} lo"));
        close(b, hi, &format!("CP {x}/{n} hi"));
    }
    let gw = [
        (0.0, 1.0, 0.0, 3.6888794541139354),
        (5.0, 2.5, 0.6493945560473684, 4.667332831729068),
        (1.0, 0.01, 2.5317807984289895, 557.1643390938898),
        (200.0, 3.0, 57.74696089381911, 76.57399388848329),
    ];
    for (x, t, lo, hi) in gw {
        let (a, b) = garwood(x, t, 0.95);
        close(a, lo, &format!("Garwood {x} in {t} h lo"));
        close(b, hi, &format!("Garwood {x} in {t} h hi"));
    }
}

const OUTCOMES: &str = r#"
[study]
seed = 21
replicates = 40
episode = 4.0
[noise]
sigma = 1e-5
[residual]
weights = "builtin:increment"
[detector]
h = 2
[fault]
type = "bias"
joints = { one_of = [1, 2, 3] }
magnitude = { log_uniform = [1e-6, 1e-2] }
onset = { uniform = [1.0, 3.0] }
[[case]]
name = "fault-free"
fault.type = "none"
[[case]]
name = "bias"
[sweep]
detector.lambda = [6.0, 12.0]
"#;

/// The summary splits the post-fault true error by outcome (false alarm,
/// quiet fault-free, detected, missed) as P(outcome) × mean given it: the
/// four shares add up to the cell mean, and each equals the same sum formed
/// from runs.parquet.
#[test]
fn the_post_fault_error_decomposes_by_outcome() {
    let dir = scratch("outcomes");
    std::fs::write(dir.join("o.toml"), OUTCOMES).unwrap();
    let study = Study::load(&dir.join("o.toml")).unwrap();
    let out = dir.join("out");
    run_study(&study, &RunOptions { threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), out.clone()) })
        .unwrap();
    let summary = scara_mc::results::table::read_parquet(&out.join("summary.parquet")).unwrap();
    let runs = scara_mc::results::table::read_parquet(&out.join("runs.parquet")).unwrap();
    let col = |df: &polars::prelude::DataFrame, c: &str| scara_mc::results::table::f64_column(df, c).unwrap();
    let (cell, err, fa, det) =
        (col(&runs, "cell"), col(&runs, "rms_err_post_xyz"), col(&runs, "false_alarm"), col(&runs, "detected"));
    let faulty: Vec<bool> =
        runs.column("fault_type").unwrap().str().unwrap().iter().map(|s| s.unwrap() != "none").collect();
    let classes = ["false_alarm", "fault_free", "detected", "missed"];
    let class_of = |i: usize| -> usize {
        if fa[i] == Some(1.0) {
            0
        } else if !faulty[i] {
            1
        } else if det[i] == Some(1.0) {
            2
        } else {
            3
        }
    };
    let mut seen = [0usize; 4];
    for (row, c) in col(&summary, "cell").iter().enumerate() {
        let mean = col(&summary, "rms_err_post_xyz_mean")[row].unwrap();
        let rows: Vec<usize> = (0..runs.height()).filter(|&i| cell[i] == *c && err[i].is_some()).collect();
        let mut total = 0.0;
        let mut p_total = 0.0;
        for (k, name) in classes.iter().enumerate() {
            let share = col(&summary, &format!("rms_err_post_xyz_share_{name}"))[row].unwrap();
            let p = col(&summary, &format!("p_{name}"))[row].unwrap();
            let mine: Vec<usize> = rows.iter().copied().filter(|&i| class_of(i) == k).collect();
            seen[k] += mine.len();
            let direct = mine.iter().map(|&i| err[i].unwrap()).sum::<f64>() / rows.len() as f64;
            assert!((share - direct).abs() <= 1e-12 * mean, "cell {c:?} {name}: {share} vs {direct}");
            assert!((p - mine.len() as f64 / rows.len() as f64).abs() < 1e-15);
            total += share;
            p_total += p;
        }
        assert!((total - mean).abs() <= 1e-12 * mean, "cell {c:?}: shares add to {total}, mean {mean}");
        assert!((p_total - 1.0).abs() < 1e-12);
    }
    assert!(seen.iter().all(|&n| n > 0), "every outcome occurs somewhere: {seen:?}");

    // An alarm within [t_f, t_f + D] (D = 1 s by default): a detection in
    // time in a faulty run, the same window's false alarm in a fault-free one.
    let (at, onset, delay) = (col(&runs, "alarm_time"), col(&runs, "fault_onset"), col(&runs, "detection_delay"));
    let in_time = col(&runs, "alarm_within_deadline");
    let mut windows = [0usize; 2];
    for i in 0..runs.height() {
        let direct = at[i].is_some_and(|t| t >= onset[i].unwrap() && t <= onset[i].unwrap() + 1.0);
        assert_eq!(in_time[i] == Some(1.0), direct, "run {i}");
        if direct {
            windows[faulty[i] as usize] += 1;
            if faulty[i] {
                assert!(det[i] == Some(1.0) && delay[i].unwrap() <= 1.0);
            }
        }
    }
    assert!(windows[0] > 0 && windows[1] > 0, "both kinds of window alarm occur: {windows:?}");
    for (row, c) in col(&summary, "cell").iter().enumerate() {
        let rows: Vec<usize> = (0..runs.height()).filter(|&i| cell[i] == *c).collect();
        let p = rows.iter().filter(|&&i| in_time[i] == Some(1.0)).count() as f64 / rows.len() as f64;
        assert!((col(&summary, "alarm_within_deadline_prob")[row].unwrap() - p).abs() < 1e-15);
    }
    // The excess detection probability: a bias cell's in-time alarm
    // probability minus that of the fault-free cell with the same λ.
    let p_in = col(&summary, "alarm_within_deadline_prob");
    let excess = col(&summary, "excess_detection_prob");
    let lambda = col(&summary, "detector.lambda");
    let kind: Vec<String> =
        summary.column("fault_type").unwrap().str().unwrap().iter().map(|s| s.unwrap().to_string()).collect();
    for row in 0..summary.height() {
        if kind[row] == "none" {
            assert_eq!(excess[row], None, "fault-free rows have no excess");
            continue;
        }
        let base = (0..summary.height()).find(|&j| kind[j] == "none" && lambda[j] == lambda[row]).unwrap();
        let want = p_in[row].unwrap() - p_in[base].unwrap();
        assert!((excess[row].unwrap() - want).abs() < 1e-15, "row {row}: {:?} vs {want}", excess[row]);
    }
    // Time to the first false alarm per cell: the Kaplan–Meier median and
    // the early/late split of the hazard, formed here from runs.parquet.
    let exposure = col(&runs, "fault_free_exposure");
    let (km, early, late, p_hazard) = (
        col(&summary, "fa_km_median_s"),
        col(&summary, "false_alarms_per_hour_early"),
        col(&summary, "false_alarms_per_hour_late"),
        col(&summary, "hazard_constant_p"),
    );
    let mut tested = 0;
    for (row, c) in col(&summary, "cell").iter().enumerate() {
        let rows: Vec<usize> = (0..runs.height()).filter(|&i| cell[i] == *c).collect();
        let t: Vec<f64> = rows.iter().map(|&i| exposure[i].unwrap()).collect();
        let e: Vec<bool> = rows.iter().map(|&i| fa[i] == Some(1.0)).collect();
        // Product-limit survival over the distinct event times.
        let mut times: Vec<f64> = t.clone();
        times.sort_by(f64::total_cmp);
        times.dedup();
        let mut s = 1.0;
        let mut median = None;
        for &u in &times {
            let deaths = (0..t.len()).filter(|&i| t[i] == u && e[i]).count() as f64;
            let at_risk = t.iter().filter(|&&x| x >= u).count() as f64;
            s *= 1.0 - deaths / at_risk;
            if s <= 0.5 && median.is_none() {
                median = Some(u);
            }
        }
        assert_eq!(km[row], median, "cell {c:?}: Kaplan–Meier median");
        let tau = 0.5 * t.iter().copied().fold(0.0, f64::max);
        let t1: f64 = t.iter().map(|&x| x.min(tau)).sum();
        let t2: f64 = t.iter().map(|&x| (x - tau).max(0.0)).sum();
        let e1 = (0..t.len()).filter(|&i| e[i] && t[i] <= tau).count() as u64;
        let e2 = (0..t.len()).filter(|&i| e[i] && t[i] > tau).count() as u64;
        if e1 + e2 > 0 && t2 > 0.0 {
            assert!((early[row].unwrap() - 3600.0 * e1 as f64 / t1).abs() < 1e-9 * early[row].unwrap().max(1.0));
            assert!((late[row].unwrap() - 3600.0 * e2 as f64 / t2).abs() < 1e-9 * late[row].unwrap().max(1.0));
            let want = scara_mc::results::stats::binomial_two_sided_p(e1, e1 + e2, t1 / (t1 + t2));
            assert!((p_hazard[row].unwrap() - want).abs() < 1e-12);
            tested += 1;
        }
    }
    assert!(tested > 0, "some cell has false alarms to test the hazard on");
}

/// Newcombe's interval for a difference of independent proportions (his
/// method 10) against the published examples (Newcombe 1998, Statistics in
/// Medicine 17:873, Table II): 56/70 − 48/80, 9/10 − 3/10, 5/56 − 0/29.
#[test]
fn newcombe_difference_matches_the_published_examples() {
    use scara_mc::results::stats::newcombe_difference;
    for (x1, n1, x2, n2, lo, hi) in [
        (56.0, 70.0, 48.0, 80.0, 0.0524, 0.3339),
        (9.0, 10.0, 3.0, 10.0, 0.1705, 0.8090),
        (5.0, 56.0, 0.0, 29.0, -0.0381, 0.1926),
    ] {
        let (a, b) = newcombe_difference(x1, n1, x2, n2, 0.95);
        assert!((a - lo).abs() < 5e-5 && (b - hi).abs() < 5e-5, "{x1}/{n1} − {x2}/{n2}: ({a}, {b}) vs ({lo}, {hi})");
    }
}

/// The delay's distribution-free quantile intervals against
/// `scipy.stats.quantile_test(x, q, p).confidence_interval(0.95)`.
#[test]
fn quantile_intervals_match_scipy() {
    use scara_mc::results::stats::quantile_interval;
    // (n, mul, m, div, p, lo, hi) for x_i = ((i·mul) mod m)/div; None = scipy's NaN.
    type Case = (u64, u64, u64, f64, f64, Option<f64>, Option<f64>);
    let cases: [Case; 6] = [
        (40, 37, 101, 7.0, 0.5, Some(4.714285714285714), Some(9.571428571428571)),
        (40, 37, 101, 7.0, 0.95, Some(12.428571428571429), None),
        (200, 37, 101, 7.0, 0.95, Some(13.142857142857142), Some(14.142857142857142)),
        (7, 3, 11, 2.0, 0.5, Some(0.0), Some(4.5)),
        (1000, 53, 997, 3.0, 0.95, Some(310.6666666666667), Some(320.0)),
        (3, 3, 11, 2.0, 0.5, None, None),
    ];
    for (n, mul, m, div, p, lo, hi) in cases {
        let x: Vec<f64> = (0..n).map(|i| ((i * mul) % m) as f64 / div).collect();
        assert_eq!(quantile_interval(&x, p, 0.95), (lo, hi), "n = {n}, p = {p}");
    }
}
