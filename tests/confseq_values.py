"""confseq's values for the cases tests/confseq.rs sends, one JSON object per
line on stdin, each answered by one number per line on stdout (full
precision). A thin wrapper: the mapping between confseq's (s, v)
parameterization and ours is in the test, written out there."""
import json
import math
import sys

from confseq import boundaries
from scipy import special

for line in sys.stdin:
    c = json.loads(line)
    kind = c["kind"]
    if kind == "normal_bound":
        x = boundaries.normal_mixture_bound(c["v"], c["alpha"], c["v_opt"], c["alpha_opt"], is_one_sided=False)
    elif kind == "beta_binomial_log":
        x = boundaries.beta_binomial_log_mixture(
            c["s"], c["v"], c["v_opt"], c["g"], c["h"], c["alpha_opt"], is_one_sided=False
        )
    elif kind == "gamma_poisson_log":
        x = boundaries.gamma_poisson_log_mixture(c["s"], c["v"], c["v_opt"], c["c"], c["alpha_opt"])
    elif kind == "ln_upper_gamma":
        # ln Q(a, x), the regularized upper incomplete gamma function
        # (nan where Q underflows, as confseq's own log of it does).
        q = special.gammaincc(c["a"], c["x"])
        x = math.log(q) if q > 0 else math.nan
    else:
        raise SystemExit(f"unknown case kind {kind!r}")
    print(repr(float(x)))
