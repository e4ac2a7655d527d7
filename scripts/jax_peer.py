#!/usr/bin/env python3
"""A plain JAX peer of scara-mc's f32 step, to measure the f32 engine against.

The same work per instance-step as `scara-mc bench` (the paper's Case 3 with
measurement noise): the RRP SCARA dynamics (docs/MODEL.md section 1) under
10 RK4 substeps (in absolute coordinates, where the tool integrates the
deviation from the reference), the noisy
measurement and its backward-difference velocity, the switched TDC with the
sign law (section 5), the 9-15-6 MLP predictor (section 6), the threshold
rule with h consecutive steps (section 7), a sensor bias after the onset,
and the true-error and torque accumulators. f32, jit + vmap over instances +
lax.scan over steps, on the CPU; the first (compiling) call is not timed.

It is a speed peer, not a reference: its random numbers are JAX's, not the
Philox stream, so its runs are not the tool's runs.

    pip install "jax[cpu]"
    bash scripts/jax-ratio.sh [INSTANCES]     (both, in one run, and their ratio)

Prints instance-steps per second (the same unit as `scara-mc bench`).
"""

import argparse
import csv
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

TS = 0.01
SUBSTEPS = 10
# Plant (docs/MODEL.md 1.1).
A1, A2, LC1, LC2 = 1.0, 1.0, 0.5, 0.5
M1, M2, M3 = 0.5, 0.3, 0.1
I1, I2, I3 = 0.02, 0.03, 0.05
G = 9.81
# Controller (the paper's gains).
MBAR, KD, K1, K2 = 0.03, 1.9, 1.5, 6.1
H, LAMBDA, ARM = 3, 5.0, 50


def read_reference(path, steps):
    rows = list(csv.DictReader(open(path)))[:steps]
    q = np.array([[float(r[k]) for k in ("q1", "q2", "q3")] for r in rows], np.float32)
    qd = np.array([[float(r[k]) for k in ("qd1", "qd2", "qd3")] for r in rows], np.float32)
    qdd = np.array([[float(r[k]) for k in ("qdd1", "qdd2", "qdd3")] for r in rows], np.float32)
    return q, qd, qdd


def accel(q, qd, tau, m3):
    c2, s2 = jnp.cos(q[1]), jnp.sin(q[1])
    beta = A1 * (M2 * LC2 + m3 * A2)
    m11 = I1 + I2 + I3 + M1 * LC1**2 + M2 * (A1**2 + LC2**2 + 2 * A1 * LC2 * c2) + m3 * (A1**2 + A2**2 + 2 * A1 * A2 * c2)
    m12 = I2 + I3 + M2 * (LC2**2 + A1 * LC2 * c2) + m3 * (A2**2 + A1 * A2 * c2)
    m22 = I2 + I3 + M2 * LC2**2 + m3 * A2**2
    b1 = tau[0] + beta * s2 * (2 * qd[0] * qd[1] + qd[1] ** 2)
    b2 = tau[1] - beta * s2 * qd[0] ** 2
    b3 = tau[2] - m3 * G
    det = m11 * m22 - m12 * m12
    return jnp.stack([(m22 * b1 - m12 * b2) / det, (m11 * b2 - m12 * b1) / det, b3 / m3])


def mlp(net, x):
    xn = (x - net["in_mean"]) / net["in_std"]
    h = jnp.tanh(net["w1"] @ xn + net["b1"])
    return (net["w2"] @ h + net["b2"]) * net["out_std"] + net["out_mean"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reference", required=True, help="CSV from `scara-mc trajectory`")
    ap.add_argument("--weights", default=os.path.join(os.path.dirname(__file__), "..", "weights", "paper_absolute.json"))
    ap.add_argument("--instances", type=int, default=16384)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    w = json.load(open(args.weights))
    n = w["net"]
    net = {
        "w1": jnp.array(n["w1"], jnp.float32).reshape(n["hidden"], n["inputs"]),
        "b1": jnp.array(n["b1"], jnp.float32),
        "w2": jnp.array(n["w2"], jnp.float32).reshape(n["outputs"], n["hidden"]),
        "b2": jnp.array(n["b2"], jnp.float32),
        "in_mean": jnp.array(n["in_mean"], jnp.float32),
        "in_std": jnp.array(n["in_std"], jnp.float32),
        "out_mean": jnp.array(n["out_mean"], jnp.float32),
        "out_std": jnp.array(n["out_std"], jnp.float32),
    }
    inv_sigma = 1.0 / jnp.array(w["sigma_r"], jnp.float32)
    q_ref, qd_ref, qdd_ref = (jnp.array(a) for a in read_reference(args.reference, args.steps))
    steps = q_ref.shape[0]
    hs = TS / SUBSTEPS
    g_nom = jnp.array([0.0, 0.0, M3 * G], jnp.float32)

    def run_one(key, onset_step):
        m3 = jnp.float32(M3)
        bias = jnp.array([0.01 * np.pi / 180, 0.01 * np.pi / 180, 0.0], jnp.float32)

        def step(carry, k):
            q, qd, tau_prev, qm1, qm2, pred, counts, alarm, switched, err_sq, tau_sq = carry
            e_true = q_ref[k] - q
            err_sq = err_sq + jnp.sum(e_true * e_true)
            noise = 1e-5 * jax.random.normal(jax.random.fold_in(key, k), (3,), jnp.float32)
            qm = q + noise + jnp.where(k >= onset_step, bias, 0.0)
            qdm = jnp.where(k >= 1, (qm - qm1) / TS, qd_ref[k])
            meas = jnp.concatenate([qm, qdm])
            # Threshold rule with h consecutive exceedances, armed from ARM.
            z = (meas - pred) * inv_sigma
            armed = (k >= ARM) & (k >= 1)
            counts = jnp.where(armed, jnp.where(jnp.abs(z) > LAMBDA, counts + 1.0, 0.0), counts)
            fired = armed & (alarm < 0) & jnp.any(counts >= H)
            alarm = jnp.where(fired, k, alarm)
            switched = switched | fired
            # Switched TDC, sign law.
            e, ed = q_ref[k] - qm, qd_ref[k] - qdm
            s = ed + KD * e
            gain = jnp.where(switched, K2, K1)
            u = qdd_ref[k] + KD * ed + gain * jnp.where(s >= 0, 1.0, -1.0)
            base = jnp.where(k >= 2, tau_prev - MBAR * (qm - 2 * qm1 + qm2) / (TS * TS), g_nom)
            tau = base + MBAR * u
            tau_sq = tau_sq + jnp.sum(tau * tau)
            pred = mlp(net, jnp.concatenate([meas, tau]))

            def substep(i, st):
                q, qd = st
                a1 = accel(q, qd, tau, m3)
                q2, qd2 = q + qd * (hs / 2), qd + a1 * (hs / 2)
                a2 = accel(q2, qd2, tau, m3)
                q3, qd3 = q + qd2 * (hs / 2), qd + a2 * (hs / 2)
                a3 = accel(q3, qd3, tau, m3)
                q4, qd4 = q + qd3 * hs, qd + a3 * hs
                a4 = accel(q4, qd4, tau, m3)
                return (q + (qd + 2 * qd2 + 2 * qd3 + qd4) * (hs / 6), qd + (a1 + 2 * a2 + 2 * a3 + a4) * (hs / 6))

            q, qd = jax.lax.fori_loop(0, SUBSTEPS, substep, (q, qd))
            return (q, qd, tau, qm, qm1, pred, counts, alarm, switched, err_sq, tau_sq), None

        z3 = jnp.zeros(3, jnp.float32)
        init = (q_ref[0], qd_ref[0], z3, q_ref[0], q_ref[0], jnp.zeros(6, jnp.float32), jnp.zeros(6, jnp.float32),
                jnp.int32(-1), jnp.bool_(False), jnp.float32(0), jnp.float32(0))
        out, _ = jax.lax.scan(step, init, jnp.arange(steps))
        return out[7], out[9], out[10]

    run = jax.jit(jax.vmap(run_one))
    keys = jax.random.split(jax.random.PRNGKey(0), args.instances)
    onsets = jnp.asarray(np.linspace(0.3, 0.7, args.instances) * steps, jnp.int32)
    jax.block_until_ready(run(keys, onsets))  # compile
    best = None
    for _ in range(args.repeats):
        t = time.perf_counter()
        alarms, _, _ = jax.block_until_ready(run(keys, onsets))
        dt = time.perf_counter() - t
        best = dt if best is None else min(best, dt)
    rate = args.instances * steps / best
    print(f"jax {jax.__version__} on {jax.devices()[0].platform} ({os.cpu_count()} cores): "
          f"{args.instances} instances x {steps} steps in {best:.3f} s: {rate:.0f} instance-steps/s "
          f"(best of {args.repeats}; {int((np.asarray(alarms) >= 0).sum())} alarmed)")


if __name__ == "__main__":
    main()
