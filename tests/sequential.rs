//! Confidence sequences (results::stats::sequential): each endpoint is where
//! its mixture martingale, integrated here by quadrature from its definition
//! (not from the closed forms the code uses), reaches 1/α; and under a look
//! after every round they cover at their level where the fixed-n intervals
//! under the same looks do not.

use scara_mc::model::rng;
use scara_mc::results::stats::{
    self, beta_binomial_cs, gamma_poisson_cs, iid_false_alarm_prob, normal_mixture_cs, normal_mixture_rho, normal_sf,
};

const CONFIDENCE: f64 = 0.95;

/// ∫ f over [a, b] by composite Simpson with `n` (even) intervals.
fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
    let h = (b - a) / n as f64;
    let inner: f64 = (1..n).map(|i| f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 }).sum();
    (f(a) + f(b) + inner) * h / 3.0
}

/// M_n(p) = ∫ θ^s (1 − θ)^(n−s) Beta(½, ½)(dθ) / (p^s (1 − p)^(n−s)); with
/// θ = sin² φ the Jeffreys prior is (2/π) dφ on (0, π/2).
fn beta_mixture(s: u64, n: u64, p: f64) -> f64 {
    let (s, f) = (s as f64, (n - s) as f64);
    let num = simpson(
        |phi: f64| phi.sin().powf(2.0 * s) * phi.cos().powf(2.0 * f),
        0.0,
        std::f64::consts::FRAC_PI_2,
        200_000,
    ) * 2.0
        / std::f64::consts::PI;
    num / (p.powf(s) * (1.0 - p).powf(f))
}

/// M_t(μ) = ∫ λ^N e^(−λT) Gamma(½, 1)(dλ) / (μ^N e^(−μT)); with λ = u² the
/// prior is (2/√π) e^(−u²) du on (0, ∞).
fn gamma_mixture(events: u64, t: f64, mu: f64) -> f64 {
    let n = events as f64;
    // In logs, shifted by the integrand's peak at u² = N/(1 + T), so that
    // u^(2N) does not overflow.
    let g = |u: f64| if n > 0.0 { 2.0 * n * u.ln() } else { 0.0 } - u * u * (1.0 + t);
    let peak = g((n / (1.0 + t)).sqrt().max(1e-300));
    let ln_num =
        peak + (simpson(|u: f64| (g(u) - peak).exp(), 0.0, 20.0, 200_000) * 2.0 / std::f64::consts::PI.sqrt()).ln();
    let ln_lik = if n > 0.0 { n * mu.ln() } else { 0.0 } - mu * t;
    (ln_num - ln_lik).exp()
}

/// M_n(μ) = ∫ exp(λ S − λ² V / 2) N(0, 1/ρ)(dλ), S = sum − n μ, V = n σ².
fn normal_mixture(sum: f64, n: u64, range: f64, mu: f64, rho: f64) -> f64 {
    let (s, v) = (sum - n as f64 * mu, (range / 2.0).powi(2) * n as f64);
    let sd = 1.0 / rho.sqrt();
    let density = |l: f64| (-0.5 * (l / sd).powi(2)).exp() / (sd * (2.0 * std::f64::consts::PI).sqrt());
    simpson(|l: f64| (l * s - l * l * v / 2.0).exp() * density(l), -40.0 * sd, 40.0 * sd, 400_000)
}

fn assert_at_bound(m: f64, what: &str) {
    let want = 1.0 / (1.0 - CONFIDENCE);
    assert!((m / want - 1.0).abs() < 1e-5, "{what}: the mixture is {m}, not 1/α = {want}");
}

#[test]
fn each_endpoint_is_where_its_mixture_martingale_reaches_one_over_alpha() {
    for (s, n) in [(3, 400), (40, 200), (0, 50), (1, 1)] {
        let (lo, hi) = beta_binomial_cs(s, n, CONFIDENCE);
        if s > 0 {
            assert_at_bound(beta_mixture(s, n, lo), &format!("beta lower, {s} of {n}"));
        } else {
            assert_eq!(lo, 0.0);
        }
        if s < n {
            assert_at_bound(beta_mixture(s, n, hi), &format!("beta upper, {s} of {n}"));
        } else {
            assert_eq!(hi, 1.0);
        }
        let centre = s as f64 / n as f64;
        assert!(beta_mixture(s, n, centre.clamp(1e-9, 1.0 - 1e-9)) < 20.0);
        assert!(lo <= centre && centre <= hi);
    }
    for (events, t) in [(5, 10.0), (0, 3.0), (120, 60.0)] {
        let (lo, hi) = gamma_poisson_cs(events, t, CONFIDENCE);
        if events > 0 {
            assert_at_bound(gamma_mixture(events, t, lo), &format!("rate lower, {events} in {t}"));
        } else {
            assert_eq!(lo, 0.0);
        }
        assert_at_bound(gamma_mixture(events, t, hi), &format!("rate upper, {events} in {t}"));
    }
    let (sum, n, range, planned) = (12.5, 300, 2.0, 1000);
    let rho = normal_mixture_rho((range / 2.0f64).powi(2) * planned as f64, 1.0 - CONFIDENCE);
    let (lo, hi) = normal_mixture_cs(sum, n, range, CONFIDENCE, planned);
    assert_at_bound(normal_mixture(sum, n, range, lo, rho), "mean lower");
    assert_at_bound(normal_mixture(sum, n, range, hi, rho), "mean upper");
}

/// The normal mixture's ρ makes it narrowest at the planned n: half and
/// twice that ρ are wider there.
#[test]
fn the_normal_mixture_is_narrowest_at_its_planned_n() {
    let (n, v) = (1000u64, 1000.0);
    let alpha = 0.05;
    let width = |rho: f64| ((v + rho) * ((v + rho) / (rho * alpha * alpha)).ln()).sqrt();
    let rho = normal_mixture_rho(v, alpha);
    assert!(width(rho) < width(rho * 2.0) && width(rho) < width(rho / 2.0));
    let (lo, hi) = normal_mixture_cs(0.0, n, 2.0, 0.95, n);
    assert!(((hi - lo) / 2.0 * n as f64 - width(rho)).abs() < 1e-9);
}

/// Looks after every round: how often an interval ever excludes the true
/// value, over `reps` repetitions.
fn ever_missed(reps: u32, looks: impl Fn(u32) -> Vec<bool>) -> u32 {
    (0..reps).filter(|&r| looks(r).into_iter().any(|covered| !covered)).count() as u32
}

/// A false alarm per episode with the exact probability of the null model
/// (the threshold rule on i.i.d. N(0, 1) z, 6 channels, the h-run chain):
/// over 2,000 repetitions looked at after every 100 episodes up to 3,000,
/// the beta-binomial sequence covers the exact value at ≥ 95 %, and
/// Clopper–Pearson under the same looks does not.
#[test]
fn under_repeated_looks_the_sequence_covers_and_clopper_pearson_does_not() {
    let p = iid_false_alarm_prob(2.0 * normal_sf(2.5), 2, 100, 6);
    assert!((0.02..0.2).contains(&p), "the premise: a probability the looks see events of: {p}");
    let (reps, rounds, per_round) = (2000, 30, 100);
    let looks = |r: u32, interval: &dyn Fn(u64, u64) -> (f64, f64)| {
        let mut k = 0;
        (1..=rounds)
            .map(|round| {
                for e in (round - 1) * per_round..round * per_round {
                    k += u64::from(rng::uniform(33, r, e, 0) < p);
                }
                let (lo, hi) = interval(k, u64::from(round * per_round));
                lo <= p && p <= hi
            })
            .collect()
    };
    let cs = ever_missed(reps, |r| looks(r, &|k, n| beta_binomial_cs(k, n, CONFIDENCE)));
    let cp = ever_missed(reps, |r| looks(r, &|k, n| stats::clopper_pearson(k as f64, n as f64, CONFIDENCE)));
    eprintln!("p = {p:.4}: ever excluded in {cs} (sequence) and {cp} (Clopper–Pearson) of {reps}");
    assert!(cs * 20 <= reps, "the sequence missed in {cs} of {reps}");
    assert!(cp * 20 > reps, "Clopper–Pearson under looks missed in only {cp} of {reps}");
}

/// Events of a Poisson process at 2 per unit, looked at after every unit
/// of exposure up to 60: the gamma–Poisson sequence covers at ≥ 95 %, the
/// Garwood interval under the same looks does not.
#[test]
fn a_rate_sequence_covers_under_repeated_looks_and_garwood_does_not() {
    let mu = 2.0;
    let (reps, looks_n) = (2000, 60);
    let looks = |r: u32, interval: &dyn Fn(u64, f64) -> (f64, f64)| {
        // Exponential gaps, from the counter generator.
        let (mut t, mut events, mut i) = (0.0, 0u64, 0u32);
        let mut next = -(1.0 - rng::uniform(34, r, i, 1)).ln() / mu;
        (1..=looks_n)
            .map(|look| {
                let end = look as f64;
                while t + next <= end {
                    t += next;
                    events += 1;
                    i += 1;
                    next = -(1.0 - rng::uniform(34, r, i, 1)).ln() / mu;
                }
                next -= end - t;
                t = end;
                let (lo, hi) = interval(events, end);
                lo <= mu && mu <= hi
            })
            .collect()
    };
    let cs = ever_missed(reps, |r| looks(r, &|k, t| gamma_poisson_cs(k, t, CONFIDENCE)));
    let gw = ever_missed(reps, |r| looks(r, &|k, t| stats::garwood(k as f64, t, CONFIDENCE)));
    eprintln!("ever excluded in {cs} (sequence) and {gw} (Garwood) of {reps}");
    assert!(cs * 20 <= reps, "the sequence missed in {cs} of {reps}");
    assert!(gw * 20 > reps, "Garwood under looks missed in only {gw} of {reps}");
}

/// Paired differences uniform on [μ − 1, μ + 1], looked at after every 20
/// pairs up to 1,000: the normal-mixture sequence covers at ≥ 95 %, the t
/// interval under the same looks does not.
#[test]
fn a_mean_sequence_covers_under_repeated_looks_and_the_t_interval_does_not() {
    let mu = 0.1;
    let (reps, rounds, per_round) = (2000, 50, 20);
    let looks = |r: u32, interval: &dyn Fn(f64, f64, u64) -> (f64, f64)| {
        let (mut sum, mut sq) = (0.0, 0.0);
        (1..=rounds)
            .map(|round| {
                for i in (round - 1) * per_round..round * per_round {
                    let d = mu - 1.0 + 2.0 * rng::uniform(35, r, i, 2);
                    sum += d;
                    sq += d * d;
                }
                let n = u64::from(round * per_round);
                let (lo, hi) = interval(sum, sq, n);
                lo <= mu && mu <= hi
            })
            .collect()
    };
    let cs = ever_missed(reps, |r| looks(r, &|sum, _, n| normal_mixture_cs(sum, n, 2.0, CONFIDENCE, 1000)));
    let t = ever_missed(reps, |r| {
        looks(r, &|sum, sq, n| {
            let mean = sum / n as f64;
            let var = (sq - n as f64 * mean * mean) / (n - 1) as f64;
            let ti = stats::t_interval(n, mean, var, CONFIDENCE).unwrap();
            (ti.lo, ti.hi)
        })
    });
    eprintln!("ever excluded in {cs} (sequence) and {t} (t interval) of {reps}");
    assert!(cs * 20 <= reps, "the sequence missed in {cs} of {reps}");
    assert!(t * 20 > reps, "the t interval under looks missed in only {t} of {reps}");
}

/// The calibration (calibration.csv's rows) carries, at each λ*, the upper
/// ends of the false-alarm sequences computed from the row's own counts,
/// never below the fixed-n one-sided bounds they stand beside.
#[test]
fn calibration_rows_carry_the_sequences_beside_the_fixed_n_bounds() {
    use scara_mc::results::calibrate::{Target, calibrate_table};
    use scara_mc::results::table::{f64_column, read_parquet};
    let text = "[study]\nseed = 9\nreplicates = 300\nepisode = 1.5\n[residual]\ngenerator = \"iid\"\n\
                [controller]\nswitching = \"never\"\n[evaluate]\nh = [1, 2, 3]\nlambda = [2, 2.5, 3, 3.5, 4, 5]\n";
    let (out, _) = crate::support::run_study_text(&crate::scratch("cs_calibration"), "cal.toml", text);
    let det = read_parquet(&out.join("detection.parquet")).unwrap();
    let col = |name: &str| f64_column(&det, name).unwrap();
    let (dh, dl, x, n, hours) =
        (col("h"), col("lambda"), col("n_false_alarm"), col("n_runs"), col("fault_free_exposure_hours"));
    let x_at = |i: usize| x[i].unwrap() as u64;
    let at = |h: Option<u32>, l: f64| (0..det.height()).find(|&i| dh[i] == h.map(f64::from) && dl[i] == Some(l));
    let (mut checked, mut settled, mut open) = (0, 0, 0);
    for target in [Target::PerHour(100.0), Target::PerHour(1000.0), Target::PerHour(3000.0)] {
        let rows = calibrate_table(&det, target, 0.95).unwrap().0;
        // Bonferroni over the table's decisions (one per h with a λ*).
        let level = 1.0 - 0.05 / rows.iter().filter(|r| r.lambda_star.is_some()).count().max(1) as f64;
        for row in rows {
            let Some(l) = row.lambda_star else {
                assert_eq!((row.settled, row.episodes_to_settle), (None, None));
                continue;
            };
            let d = at(row.h, l).unwrap();
            let (x, n, t) = (x[d].unwrap() as u64, n[d].unwrap() as u64, hours[d].unwrap());
            assert_eq!(row.false_alarms_per_hour_cs_hi, Some(gamma_poisson_cs(x, t, 0.95).1));
            assert_eq!(row.false_alarm_prob_cs_hi, Some(beta_binomial_cs(x, n, 0.95).1));
            assert!(row.false_alarms_per_hour_cs_hi >= row.false_alarms_per_hour_hi);
            assert!(row.false_alarm_prob_cs_hi >= row.false_alarm_prob_hi);
            // Settled: the sequence at λ* under the target, and at the next
            // smaller λ of the grid above it (none below λ = 2).
            let v = target.value();
            let grid = [2.0, 2.5, 3.0, 3.5, 4.0, 5.0];
            let below = grid.iter().rev().find(|&&g| g < l).map(|&g| at(row.h, g).unwrap());
            let above_target = below.is_none_or(|b| gamma_poisson_cs(x_at(b), hours[b].unwrap(), level).0 > v);
            let want = gamma_poisson_cs(x, t, level).1 <= v && above_target;
            assert_eq!(row.settled, Some(want), "h {:?}, λ* {l}, target {v}", row.h);
            assert_eq!(row.settled_confidence, Some(level));
            if want {
                settled += 1;
                assert_eq!(row.episodes_to_settle, Some(0.0));
            } else {
                open += 1;
            }
            checked += 1;
        }
    }
    eprintln!("{checked} decisions: {settled} settled, {open} not");
    assert!(checked >= 3 && settled >= 1 && open >= 1, "{checked} decisions: {settled} settled, {open} not");
}

/// Detection at λ* carries its own beta-binomial sequence: from the
/// detection table's n_detected of n_faulty at that (case, h, λ), around
/// the estimate and no narrower than its Clopper–Pearson interval.
#[test]
fn detection_at_lambda_star_carries_its_sequence() {
    use scara_mc::results::calibrate::{Target, calibrate_table};
    use scara_mc::results::table::{f64_column, read_parquet, strs};
    let text = "[study]\nseed = 4\nreplicates = 400\nepisode = 2.0\n[residual]\nweights = \"builtin:increment\"\n\
                [controller]\nswitching = \"never\"\n[fault]\njoints = [1]\nonset = 1.2\nmagnitude = 1e-3\n\
                [[case]]\nname = \"fault-free\"\nfault.type = \"none\"\n[[case]]\nname = \"bias\"\nfault.type = \"bias\"\n\
                [evaluate]\nh = [1, 3]\nlambda = [3, 5, 10, 20, 50]\n";
    let (out, _) = crate::support::run_study_text(&crate::scratch("cs_detection"), "det.toml", text);
    let det = read_parquet(&out.join("detection.parquet")).unwrap();
    let col = |name: &str| f64_column(&det, name).unwrap();
    let (dh, dl, x, n) = (col("h"), col("lambda"), col("n_detected"), col("n_faulty"));
    let case = strs(&det, "case").unwrap();
    let mut checked = 0;
    for row in calibrate_table(&det, Target::PerHour(300.0), 0.95).unwrap().0 {
        let (Some(l), Some(c)) = (row.lambda_star, row.fault_case.as_deref()) else { continue };
        let i = (0..det.height()).find(|&i| dh[i] == row.h.map(f64::from) && dl[i] == Some(l) && case[i] == c);
        let i = i.expect("the faulty row at λ*");
        let (x, n) = (x[i].unwrap() as u64, n[i].unwrap() as u64);
        let (lo, hi) = row.detection_prob_cs.expect("a faulty case at λ*");
        assert_eq!((lo, hi), beta_binomial_cs(x, n, 0.95));
        let (p, p_lo, p_hi) = (row.detection[0].unwrap(), row.detection[1].unwrap(), row.detection[2].unwrap());
        assert!(lo <= p && p <= hi && lo <= p_lo && hi >= p_hi, "{lo} {p_lo} {p} {p_hi} {hi}");
        checked += 1;
    }
    assert!(checked >= 1, "some h has a λ* with detection at it");
}
