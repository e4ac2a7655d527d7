//! The h-consecutive rule on i.i.d. residuals in closed form: its expected
//! run length and its false-alarm probability over an episode (an exact
//! Markov chain), the null model's yardsticks.

/// The analytic expected number of i.i.d. samples up to and including the
/// first run of h consecutive exceedances, each with probability p:
/// (1 − p^h) / ((1 − p) p^h).
pub fn expected_run_length(p: f64, h: u32) -> f64 {
    let ph = p.powi(h as i32);
    (1.0 - ph) / ((1.0 - p) * ph)
}

/// False alarms per hour of the threshold rule on i.i.d. standard normal
/// residuals in 6 independent channels, `ts` seconds a step: each exceeds λ
/// with p = 2 (1 − Φ(λ)), and the first run of h in any of 6 channels comes
/// after about ARL(p, h)/6 steps (docs/MODEL.md §7).
pub fn iid_false_alarms_per_hour(lambda: f64, h: u32, ts: f64) -> f64 {
    let p = 2.0 * super::normal_sf(lambda);
    6.0 * 3600.0 / (expected_run_length(p, h) * ts)
}

/// The exact probability that the threshold rule alarms within `steps`
/// armed steps on i.i.d. residuals: each of `channels` independent channels
/// exceeds λ with probability p per step, and an alarm is a run of h
/// exceedances on any channel (the Markov chain over the current run length
/// 0 … h − 1, "fired" absorbing).
pub fn iid_false_alarm_prob(p: f64, h: u32, steps: u32, channels: u32) -> f64 {
    let h = h.max(1) as usize;
    let mut run = vec![0.0; h];
    run[0] = 1.0;
    let mut fired = 0.0;
    for _ in 0..steps {
        let mut next = vec![0.0; h];
        for (len, &mass) in run.iter().enumerate() {
            next[0] += mass * (1.0 - p);
            if len + 1 < h { next[len + 1] += mass * p } else { fired += mass * p }
        }
        run = next;
    }
    // 1 − (1 − fired)^channels, without cancellation for small `fired`.
    -(channels as f64 * (-fired).ln_1p()).exp_m1()
}

#[cfg(test)]
mod chain_tests {
    use super::iid_false_alarm_prob;

    /// h = 1 is the closed form 1 − (1 − p)^(steps · channels); h = 2 over 3
    /// steps on one channel is the enumeration of the 8 sequences.
    #[test]
    fn the_chain_matches_closed_forms() {
        let (p, n) = (0.01_f64, 200);
        let closed = 1.0 - (1.0 - p).powi(6 * n);
        assert!((iid_false_alarm_prob(p, 1, n as u32, 6) - closed).abs() < 1e-14);
        let q = 0.3;
        // Runs of two in 3 steps: 110, 011, 111.
        let enumerated = q * q * (1.0 - q) + (1.0 - q) * q * q + q * q * q;
        assert!((iid_false_alarm_prob(q, 2, 3, 1) - enumerated).abs() < 1e-15);
    }
}

#[cfg(test)]
mod tests {
    /// At λ = Φ⁻¹(0.75) each channel exceeds with p = 1/2, so for h = 1 the
    /// expected run length is (1 − p)/((1 − p) p) = 2 steps per channel and
    /// 6 channels alarm 6 · 3600 / (2 t_s) times an hour.
    #[test]
    fn the_iid_rate_is_six_channels_over_the_run_length() {
        let lambda = 0.674_489_750_196_081_7;
        let got = super::iid_false_alarms_per_hour(lambda, 1, 0.01);
        assert!((got / 1.08e6 - 1.0).abs() < 1e-9, "{got}");
        // h = 2: (1 − 1/4) / ((1/2)(1/4)) = 6 steps.
        let got = super::iid_false_alarms_per_hour(lambda, 2, 0.01);
        assert!((got / (6.0 * 3600.0 / 0.06) - 1.0).abs() < 1e-9, "{got}");
    }
}
