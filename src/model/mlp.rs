//! The one-hidden-layer perceptron (docs/MODEL.md §6): inference, seeded training
//! with Adam, and the versioned weights files.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::Real;
use crate::error::{FieldError, InputError};
use crate::model::rng::Stream;

/// Widest hidden layer the stack buffers of inference hold.
pub const MAX_HIDDEN: usize = 64;
/// Widest input or output layer.
pub const MAX_IO: usize = 16;

/// x → W2 tanh(W1 x̃ + b1) + b2, de-normalised, where x̃ is x normalised with
/// the training set's mean and standard deviation. Row-major weights:
/// `w1[h * inputs + i]`, `w2[o * hidden + h]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mlp {
    pub inputs: usize,
    pub hidden: usize,
    pub outputs: usize,
    pub w1: Vec<Real>,
    pub b1: Vec<Real>,
    pub w2: Vec<Real>,
    pub b2: Vec<Real>,
    pub in_mean: Vec<Real>,
    pub in_std: Vec<Real>,
    pub out_mean: Vec<Real>,
    pub out_std: Vec<Real>,
}

impl Mlp {
    /// Glorot-uniform weights from `seed`, zero biases, identity normalisation.
    pub fn new(inputs: usize, hidden: usize, outputs: usize, seed: u64) -> Mlp {
        let mut s = Stream::new(seed, 1);
        let mut glorot = |fan_in: usize, fan_out: usize, n: usize| -> Vec<Real> {
            let lim = (6.0 / (fan_in + fan_out) as Real).sqrt();
            (0..n).map(|_| (2.0 * s.uniform() - 1.0) * lim).collect()
        };
        let w1 = glorot(inputs, hidden, hidden * inputs);
        let w2 = glorot(hidden, outputs, outputs * hidden);
        Mlp {
            inputs,
            hidden,
            outputs,
            w1,
            b1: vec![0.0; hidden],
            w2,
            b2: vec![0.0; outputs],
            in_mean: vec![0.0; inputs],
            in_std: vec![1.0; inputs],
            out_mean: vec![0.0; outputs],
            out_std: vec![1.0; outputs],
        }
    }

    /// The network's output for raw input `x`, de-normalised, into `out`.
    pub fn forward(&self, x: &[Real], out: &mut [Real]) {
        let mut xn = [0.0; MAX_IO];
        for i in 0..self.inputs {
            xn[i] = (x[i] - self.in_mean[i]) / self.in_std[i];
        }
        let mut h = [0.0; MAX_HIDDEN];
        self.hidden_layer(&xn[..self.inputs], &mut h);
        for o in 0..self.outputs {
            let row = &self.w2[o * self.hidden..(o + 1) * self.hidden];
            let mut acc = self.b2[o];
            for j in 0..self.hidden {
                acc += row[j] * h[j];
            }
            out[o] = acc * self.out_std[o] + self.out_mean[o];
        }
    }

    fn hidden_layer(&self, xn: &[Real], h: &mut [Real]) {
        for j in 0..self.hidden {
            let row = &self.w1[j * self.inputs..(j + 1) * self.inputs];
            let mut acc = self.b1[j];
            for i in 0..self.inputs {
                acc += row[i] * xn[i];
            }
            h[j] = acc.tanh();
        }
    }

    /// Refuses a net whose arrays do not match its stated shape, or whose
    /// numbers are not finite, or whose spreads are not positive.
    /// The net's shape and values, for a use with `inputs` and `outputs`;
    /// fields are named relative to the net.
    pub fn check(&self, inputs: usize, outputs: usize) -> Result<(), FieldError> {
        if self.inputs != inputs || self.outputs != outputs {
            return Err(FieldError::new(
                "inputs",
                format!(
                    "the net has {} inputs and {} outputs; this use needs {inputs} and {outputs}",
                    self.inputs, self.outputs
                ),
            ));
        }
        if self.hidden == 0 || self.hidden > MAX_HIDDEN {
            return Err(FieldError::new("hidden", format!("hidden width {} is outside 1..={MAX_HIDDEN}", self.hidden)));
        }
        let shapes = [
            ("w1", self.w1.len(), self.hidden * self.inputs),
            ("b1", self.b1.len(), self.hidden),
            ("w2", self.w2.len(), self.outputs * self.hidden),
            ("b2", self.b2.len(), self.outputs),
            ("in_mean", self.in_mean.len(), self.inputs),
            ("in_std", self.in_std.len(), self.inputs),
            ("out_mean", self.out_mean.len(), self.outputs),
            ("out_std", self.out_std.len(), self.outputs),
        ];
        for (name, got, want) in shapes {
            if got != want {
                return Err(FieldError::new(name, format!("has {got} values, its shape needs {want}")));
            }
        }
        let all = [&self.w1, &self.b1, &self.w2, &self.b2, &self.in_mean, &self.in_std, &self.out_mean, &self.out_std];
        let names = ["w1", "b1", "w2", "b2", "in_mean", "in_std", "out_mean", "out_std"];
        if let Some((name, _)) = names.iter().zip(all).find(|(_, v)| v.iter().any(|x| !x.is_finite())) {
            return Err(FieldError::new(*name, "a weight or normalisation value is not finite"));
        }
        for (name, v) in [("in_std", &self.in_std), ("out_std", &self.out_std)] {
            if v.iter().any(|&s| s <= 0.0) {
                return Err(FieldError::new(name, "a normalisation standard deviation is not positive"));
            }
        }
        Ok(())
    }
}

/// What a training run minimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Loss {
    /// Mean squared error of the normalised outputs (regression).
    MeanSquared,
    /// Softmax cross-entropy against a class index stored in `targets[0]`.
    CrossEntropy,
}

/// Adam settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSettings {
    pub hidden: usize,
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: Real,
    pub seed: u64,
}

/// Mean and standard deviation of each column of `rows` (std floored so a
/// constant column does not divide by zero).
pub fn column_stats(rows: &[Vec<Real>], width: usize) -> (Vec<Real>, Vec<Real>) {
    let n = rows.len() as Real;
    let mean: Vec<Real> = (0..width).map(|c| rows.iter().map(|r| r[c]).sum::<Real>() / n).collect();
    let std = (0..width)
        .map(|c| {
            let var = rows.iter().map(|r| (r[c] - mean[c]).powi(2)).sum::<Real>() / n;
            var.sqrt().max(1e-12)
        })
        .collect();
    (mean, std)
}

/// Trains a fresh net on (inputs, targets) with Adam, mini-batches shuffled by
/// a counter-based stream: the same data and settings give the same weights
/// bit for bit. For `MeanSquared` the input and output normalisation are the
/// data's statistics; for `CrossEntropy` the outputs are raw logits.
pub fn train(inputs: &[Vec<Real>], targets: &[Vec<Real>], outputs: usize, loss: Loss, cfg: &TrainSettings) -> Mlp {
    assert_eq!(inputs.len(), targets.len());
    assert!(!inputs.is_empty(), "no training samples");
    let n_in = inputs[0].len();
    let mut net = Mlp::new(n_in, cfg.hidden, outputs, cfg.seed);
    let (in_mean, in_std) = column_stats(inputs, n_in);
    net.in_mean = in_mean;
    net.in_std = in_std;
    if loss == Loss::MeanSquared {
        let (m, s) = column_stats(targets, outputs);
        net.out_mean = m;
        net.out_std = s;
    }
    let xs: Vec<Vec<Real>> =
        inputs.iter().map(|x| (0..n_in).map(|i| (x[i] - net.in_mean[i]) / net.in_std[i]).collect()).collect();
    let ys: Vec<Vec<Real>> = match loss {
        Loss::MeanSquared => {
            targets.iter().map(|y| (0..outputs).map(|o| (y[o] - net.out_mean[o]) / net.out_std[o]).collect()).collect()
        }
        Loss::CrossEntropy => targets.to_vec(),
    };

    let n_params = net.w1.len() + net.b1.len() + net.w2.len() + net.b2.len();
    let mut adam = Adam::new(n_params, cfg.learning_rate);
    let mut grad = vec![0.0; n_params];
    let mut order: Vec<usize> = (0..xs.len()).collect();
    let mut stream = Stream::new(cfg.seed, 2);
    for _epoch in 0..cfg.epochs {
        stream.shuffle(&mut order);
        for batch in order.chunks(cfg.batch.max(1)) {
            grad.iter_mut().for_each(|g| *g = 0.0);
            for &i in batch {
                accumulate_gradient(&net, &xs[i], &ys[i], loss, &mut grad);
            }
            let scale = 1.0 / batch.len() as Real;
            grad.iter_mut().for_each(|g| *g *= scale);
            let mut params = flatten(&net);
            adam.update(&mut params, &grad);
            unflatten(&mut net, &params);
        }
    }
    net
}

fn flatten(net: &Mlp) -> Vec<Real> {
    [&net.w1, &net.b1, &net.w2, &net.b2].iter().flat_map(|v| v.iter().copied()).collect()
}

fn unflatten(net: &mut Mlp, p: &[Real]) {
    let mut at = 0;
    for v in [&mut net.w1, &mut net.b1, &mut net.w2, &mut net.b2] {
        let n = v.len();
        v.copy_from_slice(&p[at..at + n]);
        at += n;
    }
}

/// Adds one sample's gradient (normalised space) to `grad`, laid out as
/// [w1, b1, w2, b2].
fn accumulate_gradient(net: &Mlp, xn: &[Real], y: &[Real], loss: Loss, grad: &mut [Real]) {
    let (ni, nh, no) = (net.inputs, net.hidden, net.outputs);
    let mut h = [0.0; MAX_HIDDEN];
    net.hidden_layer(xn, &mut h);
    let mut out = [0.0; MAX_IO];
    for o in 0..no {
        out[o] = net.b2[o] + (0..nh).map(|j| net.w2[o * nh + j] * h[j]).sum::<Real>();
    }
    let mut dy = [0.0; MAX_IO];
    match loss {
        Loss::MeanSquared => {
            for o in 0..no {
                dy[o] = 2.0 * (out[o] - y[o]) / no as Real;
            }
        }
        Loss::CrossEntropy => {
            let max = out[..no].iter().cloned().fold(Real::NEG_INFINITY, Real::max);
            let sum: Real = out[..no].iter().map(|&z| (z - max).exp()).sum();
            let class = y[0] as usize;
            for o in 0..no {
                dy[o] = (out[o] - max).exp() / sum - if o == class { 1.0 } else { 0.0 };
            }
        }
    }
    let (g_w1, rest) = grad.split_at_mut(nh * ni);
    let (g_b1, rest) = rest.split_at_mut(nh);
    let (g_w2, g_b2) = rest.split_at_mut(no * nh);
    let mut dh = [0.0; MAX_HIDDEN];
    for o in 0..no {
        g_b2[o] += dy[o];
        for j in 0..nh {
            g_w2[o * nh + j] += dy[o] * h[j];
            dh[j] += net.w2[o * nh + j] * dy[o];
        }
    }
    for j in 0..nh {
        let dz = dh[j] * (1.0 - h[j] * h[j]);
        g_b1[j] += dz;
        for i in 0..ni {
            g_w1[j * ni + i] += dz * xn[i];
        }
    }
}

struct Adam {
    m: Vec<Real>,
    v: Vec<Real>,
    t: i32,
    lr: Real,
}

impl Adam {
    const BETA1: Real = 0.9;
    const BETA2: Real = 0.999;
    const EPS: Real = 1e-8;

    fn new(n: usize, lr: Real) -> Adam {
        Adam { m: vec![0.0; n], v: vec![0.0; n], t: 0, lr }
    }

    fn update(&mut self, params: &mut [Real], grad: &[Real]) {
        self.t += 1;
        let c1 = 1.0 - Self::BETA1.powi(self.t);
        let c2 = 1.0 - Self::BETA2.powi(self.t);
        for i in 0..params.len() {
            self.m[i] = Self::BETA1 * self.m[i] + (1.0 - Self::BETA1) * grad[i];
            self.v[i] = Self::BETA2 * self.v[i] + (1.0 - Self::BETA2) * grad[i] * grad[i];
            params[i] -= self.lr * (self.m[i] / c1) / ((self.v[i] / c2).sqrt() + Self::EPS);
        }
    }
}

/// What the predictor's six outputs mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    /// (q, q̇) at k + 1 (the paper's net).
    Absolute,
    /// (q, q̇)_{k+1} − (q, q̇)_k.
    Increment,
}

pub const WEIGHTS_FORMAT: &str = "scara-mc-weights";
pub const WEIGHTS_VERSION: u32 = 1;

/// A trained residual generator: the 9-input, 6-output predictor, and what
/// was measured of it. The fault-free residual spread σ̂_r (per channel,
/// series-parallel, on the validation run) scales the detector thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictorWeights {
    pub format: String,
    pub version: u32,
    pub target: Target,
    pub net: Mlp,
    pub sigma_r: [Real; 6],
    pub train_rmse: [Real; 6],
    pub validation_rmse: [Real; 6],
    /// The training file's settings, for the record.
    pub training: serde_json::Value,
}

/// A trained fault classifier: residual / σ̂_r (6 inputs) to scores for
/// {no fault, joint 1, joint 2, joint 3}.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassifierWeights {
    pub format: String,
    pub version: u32,
    pub net: Mlp,
    pub train_accuracy: Real,
    pub validation_accuracy: Real,
    pub training: serde_json::Value,
}

fn check_header(format: &str, version: u32) -> Result<(), FieldError> {
    if format != WEIGHTS_FORMAT {
        return Err(FieldError::new("format", format!("is {format:?}, expected {WEIGHTS_FORMAT:?}")));
    }
    if version != WEIGHTS_VERSION {
        return Err(FieldError::new("version", format!("is {version}; this tool reads version {WEIGHTS_VERSION}")));
    }
    Ok(())
}

/// Parses and validates weights from JSON text; `file` names it in errors.
pub fn parse_weights<T: serde::de::DeserializeOwned>(
    text: &str,
    file: &str,
    validate: fn(&T) -> Result<(), FieldError>,
) -> Result<T, InputError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let w: T = serde_path_to_error::deserialize(de).map_err(|e| {
        let field = if e.path().to_string() == "." { "(syntax)".to_string() } else { e.path().to_string() };
        FieldError::new(field, crate::error::plain(&e.inner().to_string())).in_file(file, "")
    })?;
    validate(&w).map_err(|e| e.in_file(file, ""))?;
    Ok(w)
}

/// Reads, parses and validates a weights file.
fn read_weights<T: serde::de::DeserializeOwned>(
    path: &Path,
    validate: fn(&T) -> Result<(), FieldError>,
) -> Result<T, InputError> {
    let file = path.display().to_string();
    let text = crate::io::read_input_text(path, crate::io::MAX_WEIGHTS_BYTES)
        .map_err(|e| InputError::unreadable(&file, &e))?;
    parse_weights(&text, &file, validate)
}

impl PredictorWeights {
    pub fn load(path: &Path) -> Result<PredictorWeights, InputError> {
        read_weights(path, PredictorWeights::validate)
    }

    pub fn validate(&self) -> Result<(), FieldError> {
        check_header(&self.format, self.version)?;
        self.net.check(9, 6).map_err(|e| e.within("net"))?;
        if self.sigma_r.iter().any(|s| !s.is_finite() || *s <= 0.0) {
            return Err(FieldError::new("sigma_r", "every residual spread must be finite and positive"));
        }
        self.check_residual_scale()
    }

    /// Refuses a net whose residual, at its own mean training input, is
    /// not finite in units of σ̂_r once squared (z² enters every decision
    /// rule): a corrupt weight or bias (1e300, say) would otherwise make
    /// every run alarm at once, with z RMS = inf.
    fn check_residual_scale(&self) -> Result<(), FieldError> {
        let x = &self.net.in_mean;
        let state = [x[0], x[1], x[2], x[3], x[4], x[5]];
        let next = self.predict(&state, &[x[6], x[7], x[8]]);
        for c in 0..6 {
            let z = (next[c] - state[c]) / self.sigma_r[c];
            if !(z * z).is_finite() {
                return Err(FieldError::new(
                    "net",
                    format!(
                        "at its mean training input the net predicts a one-step change of {:e} on channel {} ({z:e} σ̂_r): its residuals on its own data would not be finite (a corrupt weight or bias?)",
                        next[c] - state[c],
                        c + 1
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The predicted (q, q̇) at k + 1 from the state (q, q̇) at k and τ_k.
    pub fn predict(&self, state: &[Real; 6], tau: &[Real; 3]) -> [Real; 6] {
        let x = [state[0], state[1], state[2], state[3], state[4], state[5], tau[0], tau[1], tau[2]];
        let mut y = [0.0; 6];
        self.net.forward(&x, &mut y);
        if self.target == Target::Increment {
            for c in 0..6 {
                y[c] += state[c];
            }
        }
        y
    }
}

impl ClassifierWeights {
    pub fn load(path: &Path) -> Result<ClassifierWeights, InputError> {
        read_weights(path, ClassifierWeights::validate)
    }

    pub fn validate(&self) -> Result<(), FieldError> {
        check_header(&self.format, self.version)?;
        self.net.check(6, 4).map_err(|e| e.within("net"))
    }

    /// The class with the largest score (the lowest index on a tie) for a
    /// normalised residual.
    pub fn classify(&self, z: &[Real; 6]) -> usize {
        let mut s = [0.0; 4];
        self.net.forward(z, &mut s);
        let mut best = 0;
        for c in 1..4 {
            if s[c] > s[best] {
                best = c;
            }
        }
        best
    }
}

/// Writes any weights struct as pretty JSON; f64 values round-trip exactly.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    crate::io::write_atomic(path, (text + "\n").as_bytes())
}
