//! The attention-based MIL head (Ilse, Tomczak, Welling 2018, gated attention) over the patch
//! tokens, in plain Rust with hand-written backpropagation.
//!
//! The frozen backbone is the instance feature extractor, so a bag is the image's patch
//! tokens `x_k` and the head is
//!
//! ```text
//! a_k = wᵀ (tanh(V x_k + b_V) ⊙ σ(U x_k + b_U)) + b_w      (hidden = rows of V and U)
//! α   = softmax(a),   z = Σ_k α_k x_k,   logits = W_c dropout(z) + b_c
//! ```
//!
//! trained full batch with cross-entropy, global gradient-norm clipping, and Adam with L2
//! weight decay (PyTorch's `Adam(weight_decay=…)`: the decay is added to the clipped
//! gradient). Every sum runs in a fixed order and the bags are split into a fixed number of
//! chunks whatever the core count, so a seed gives bit-identical parameters everywhere.

use super::config::MilConfig;
use super::heads::argmax;
use super::rng::SplitMix64;

/// Bags are split into this many chunks for the gradient, each on its own thread; the
/// number is fixed (not the core count) because it fixes the order of the float sums.
const GRAD_CHUNKS: usize = 2;
const ADAM_BETA1: f32 = 0.9;
const ADAM_BETA2: f32 = 0.999;
const ADAM_EPS: f32 = 1e-8;

/// A trained (or initial) MIL head: its sizes and one flat parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct MilModel {
    din: usize,
    hidden: usize,
    classes: usize,
    params: Vec<f32>,
}

/// Offsets of each parameter block in the flat vector.
struct Layout {
    vu: usize,
    b_vu: usize,
    w: usize,
    b_w: usize,
    wc: usize,
    b_c: usize,
    len: usize,
}

impl Layout {
    fn new(din: usize, hidden: usize, classes: usize) -> Self {
        let vu = 0;
        let b_vu = vu + 2 * hidden * din;
        let w = b_vu + 2 * hidden;
        let b_w = w + hidden;
        let wc = b_w + 1;
        let b_c = wc + classes * din;
        let len = b_c + classes;
        Layout {
            vu,
            b_vu,
            w,
            b_w,
            wc,
            b_c,
            len,
        }
    }
}

/// What one forward pass keeps for the backward pass.
struct Trace {
    /// tanh(V x + b_V), `[P][hidden]`.
    av: Vec<f32>,
    /// σ(U x + b_U), `[P][hidden]`.
    au: Vec<f32>,
    alpha: Vec<f32>,
    /// The pooled feature after dropout.
    zd: Vec<f32>,
    probs: Vec<f32>,
}

impl MilModel {
    /// A head initialised as PyTorch's `nn.Linear` does: weights and biases uniform in
    /// ±1/√fan_in.
    pub fn init(din: usize, hidden: usize, classes: usize, rng_seed: u64) -> Self {
        let l = Layout::new(din, hidden, classes);
        let mut rng = SplitMix64::new(rng_seed);
        let mut params = vec![0f32; l.len];
        let bound_in = 1.0 / (din as f32).sqrt();
        let bound_h = 1.0 / (hidden as f32).sqrt();
        for p in &mut params[l.vu..l.w] {
            *p = rng.symmetric(bound_in);
        }
        for p in &mut params[l.w..l.wc] {
            *p = rng.symmetric(bound_h);
        }
        for p in &mut params[l.wc..l.len] {
            *p = rng.symmetric(bound_in);
        }
        MilModel {
            din,
            hidden,
            classes,
            params,
        }
    }

    /// Rebuilds a head from its sizes and parameters (as serialised); `None` when the
    /// parameter count does not fit the sizes.
    pub fn from_parts(din: usize, hidden: usize, classes: usize, params: Vec<f32>) -> Option<Self> {
        (params.len() == Layout::new(din, hidden, classes).len).then_some(MilModel {
            din,
            hidden,
            classes,
            params,
        })
    }

    /// Instance width, hidden units, classes.
    pub fn sizes(&self) -> (usize, usize, usize) {
        (self.din, self.hidden, self.classes)
    }

    /// The flat parameters (V;U, b_V;b_U, w, b_w, W_c, b_c).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Class probabilities of a bag (`P·din` values, instance-major), without dropout.
    pub fn predict(&self, bag: &[f32]) -> Vec<f32> {
        self.forward(bag, None).probs
    }

    fn forward(&self, bag: &[f32], mask: Option<&[f32]>) -> Trace {
        let (din, h, c) = (self.din, self.hidden, self.classes);
        let l = Layout::new(din, h, c);
        let p = &self.params;
        let n = bag.len() / din;
        let mut av = vec![0f32; n * h];
        let mut au = vec![0f32; n * h];
        let mut a = vec![0f32; n];
        for k in 0..n {
            let x = &bag[k * din..(k + 1) * din];
            let mut ak = p[l.b_w];
            for j in 0..h {
                let v = dot(x, &p[l.vu + j * din..l.vu + (j + 1) * din]) + p[l.b_vu + j];
                let u =
                    dot(x, &p[l.vu + (h + j) * din..l.vu + (h + j + 1) * din]) + p[l.b_vu + h + j];
                let (tv, su) = (v.tanh(), sigmoid(u));
                av[k * h + j] = tv;
                au[k * h + j] = su;
                ak += p[l.w + j] * tv * su;
            }
            a[k] = ak;
        }
        let alpha = softmax(&a);
        let mut zd = vec![0f32; din];
        for (k, ak) in alpha.iter().enumerate() {
            axpy(&mut zd, *ak, &bag[k * din..(k + 1) * din]);
        }
        if let Some(m) = mask {
            zd.iter_mut().zip(m).for_each(|(z, m)| *z *= m);
        }
        let logits: Vec<f32> = (0..c)
            .map(|i| dot(&zd, &p[l.wc + i * din..l.wc + (i + 1) * din]) + p[l.b_c + i])
            .collect();
        Trace {
            av,
            au,
            alpha,
            zd,
            probs: softmax(&logits),
        }
    }

    /// Adds to `grad` the gradient of `weight ·` cross-entropy of one bag; returns its loss
    /// (natural log, unweighted).
    fn backward(
        &self,
        bag: &[f32],
        label: usize,
        mask: Option<&[f32]>,
        weight: f32,
        grad: &mut [f32],
    ) -> f64 {
        let (din, h, c) = (self.din, self.hidden, self.classes);
        let l = Layout::new(din, h, c);
        let p = &self.params;
        let n = bag.len() / din;
        let t = self.forward(bag, mask);
        let loss = -f64::from(t.probs[label].max(f32::MIN_POSITIVE)).ln();
        let mut dz = vec![0f32; din];
        for i in 0..c {
            let dl = weight * (t.probs[i] - if i == label { 1.0 } else { 0.0 });
            axpy(&mut grad[l.wc + i * din..l.wc + (i + 1) * din], dl, &t.zd);
            grad[l.b_c + i] += dl;
            axpy(&mut dz, dl, &p[l.wc + i * din..l.wc + (i + 1) * din]);
        }
        if let Some(m) = mask {
            dz.iter_mut().zip(m).for_each(|(d, m)| *d *= m);
        }
        let dalpha: Vec<f32> = (0..n)
            .map(|k| dot(&dz, &bag[k * din..(k + 1) * din]))
            .collect();
        let mean: f32 = t.alpha.iter().zip(&dalpha).map(|(a, d)| a * d).sum();
        let mut dpre = vec![0f32; n * 2 * h];
        for k in 0..n {
            let da = t.alpha[k] * (dalpha[k] - mean);
            grad[l.b_w] += da;
            for j in 0..h {
                let (tv, su) = (t.av[k * h + j], t.au[k * h + j]);
                grad[l.w + j] += da * tv * su;
                let dg = da * p[l.w + j];
                dpre[k * 2 * h + j] = dg * su * (1.0 - tv * tv);
                dpre[k * 2 * h + h + j] = dg * tv * su * (1.0 - su);
            }
        }
        for j in 0..2 * h {
            let row = &mut grad[l.vu + j * din..l.vu + (j + 1) * din];
            let mut db = 0f32;
            for k in 0..n {
                let d = dpre[k * 2 * h + j];
                if d != 0.0 {
                    axpy(row, d, &bag[k * din..(k + 1) * din]);
                    db += d;
                }
            }
            grad[l.b_vu + j] += db;
        }
        loss
    }

    /// Mean cross-entropy over the bags and its gradient.
    fn loss_and_grad(
        &self,
        bags: &[&[f32]],
        labels: &[usize],
        masks: Option<&[Vec<f32>]>,
    ) -> (f64, Vec<f32>) {
        let len = self.params.len();
        let weight = 1.0 / bags.len() as f32;
        let per_chunk = bags.len().div_ceil(GRAD_CHUNKS).max(1);
        let chunk = |start: usize| {
            let mut g = vec![0f32; len];
            let mut loss = 0f64;
            for i in start..(start + per_chunk).min(bags.len()) {
                let m = masks.map(|m| m[i].as_slice());
                loss += self.backward(bags[i], labels[i], m, weight, &mut g);
            }
            (loss, g)
        };
        let parts: Vec<(f64, Vec<f32>)> = std::thread::scope(|s| {
            let handles: Vec<_> = (1..GRAD_CHUNKS)
                .map(|c| c * per_chunk)
                .filter(|&start| start < bags.len())
                .map(|start| s.spawn(move || chunk(start)))
                .collect();
            let mut parts = vec![chunk(0)];
            // A worker only panics on a bug (indices are checked by the caller); re-raise.
            parts.extend(
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))),
            );
            parts
        });
        let mut total = vec![0f32; len];
        let mut loss = 0f64;
        for (l, g) in parts {
            loss += l;
            total.iter_mut().zip(&g).for_each(|(t, g)| *t += g);
        }
        (loss / bags.len() as f64, total)
    }

    /// Trains a head on bags (each `P·din` values) with labels in `0..classes`, full batch.
    /// Returns the head and the loss of its last epoch.
    pub fn train(
        bags: &[&[f32]],
        labels: &[usize],
        din: usize,
        classes: usize,
        cfg: &MilConfig,
        seed: u64,
    ) -> (Self, f64) {
        let mut model = MilModel::init(din, cfg.hidden, classes, seed);
        // Dropout draws from its own stream so the initialisation does not shift it.
        let mut drop_rng = SplitMix64::new(seed ^ 0xD0_0D_0D_0D_0D_0D_0D_0D);
        let len = model.params.len();
        let (mut m, mut v) = (vec![0f32; len], vec![0f32; len]);
        let keep = 1.0 - cfg.dropout;
        let mut last = f64::NAN;
        for epoch in 1..=cfg.epochs {
            let masks: Option<Vec<Vec<f32>>> = (cfg.dropout > 0.0).then(|| {
                bags.iter()
                    .map(|_| {
                        (0..din)
                            .map(|_| {
                                if drop_rng.next_f32() < keep {
                                    1.0 / keep
                                } else {
                                    0.0
                                }
                            })
                            .collect()
                    })
                    .collect()
            });
            let (loss, mut g) = model.loss_and_grad(bags, labels, masks.as_deref());
            last = loss;
            let norm = g
                .iter()
                .map(|x| f64::from(*x) * f64::from(*x))
                .sum::<f64>()
                .sqrt() as f32;
            let coef = cfg.clip_norm / (norm + 1e-6);
            if coef < 1.0 {
                g.iter_mut().for_each(|x| *x *= coef);
            }
            let b1t = 1.0 - ADAM_BETA1.powi(epoch as i32);
            let b2t = 1.0 - ADAM_BETA2.powi(epoch as i32);
            for i in 0..len {
                let gi = g[i] + cfg.weight_decay * model.params[i];
                m[i] = ADAM_BETA1 * m[i] + (1.0 - ADAM_BETA1) * gi;
                v[i] = ADAM_BETA2 * v[i] + (1.0 - ADAM_BETA2) * gi * gi;
                let (mh, vh) = (m[i] / b1t, v[i] / b2t);
                model.params[i] -= cfg.lr * mh / (vh.sqrt() + ADAM_EPS);
            }
        }
        (model, last)
    }

    /// The most probable class of a bag and every class's probability.
    pub fn classify(&self, bag: &[f32]) -> (usize, Vec<f32>) {
        let probs = self.predict(bag);
        (argmax(&probs), probs)
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn softmax(x: &[f32]) -> Vec<f32> {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = x.iter().map(|v| (v - max).exp()).collect();
    let s: f32 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

/// Dot product with eight independent accumulators (so the compiler can vectorise it) summed
/// in a fixed order (the AEGP baseline's autoencoder uses it too).
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    let mut s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// `y += a · x`.
pub fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    y.iter_mut().zip(x).for_each(|(y, x)| *y += a * x);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bags(n: usize, p: usize, din: usize, seed: u64) -> Vec<Vec<f32>> {
        let mut r = SplitMix64::new(seed);
        (0..n)
            .map(|_| (0..p * din).map(|_| r.symmetric(1.0)).collect())
            .collect()
    }

    #[test]
    fn switcher_mil_gradient_matches_finite_differences() {
        // Widths that are and are not multiples of `dot`'s eight lanes.
        for (din, hidden) in [(6, 4), (11, 3), (17, 5)] {
            gradient_check(din, hidden);
        }
    }

    fn gradient_check(din: usize, hidden: usize) {
        let classes = 3;
        let data = bags(3, 5, din, 7);
        let refs: Vec<&[f32]> = data.iter().map(Vec::as_slice).collect();
        let labels = [0, 2, 1];
        // A fixed dropout mask, with dropped and scaled entries, so its path is checked too.
        let masks: Vec<Vec<f32>> = (0..3)
            .map(|b| {
                (0..din)
                    .map(|i| if (i + b) % 4 == 0 { 0.0 } else { 1.0 / 0.9 })
                    .collect()
            })
            .collect();
        let mut model = MilModel::init(din, hidden, classes, 11);
        // Larger weights than the init so every path carries a gradient worth checking.
        model.params.iter_mut().for_each(|p| *p *= 3.0);
        let (_, g) = model.loss_and_grad(&refs, &labels, Some(&masks));
        let eps = 1e-3f32;
        let mut worst = 0f64;
        for (i, &gi) in g.iter().enumerate() {
            let mut plus = model.clone();
            plus.params[i] += eps;
            let mut minus = model.clone();
            minus.params[i] -= eps;
            let lp = plus.loss_and_grad(&refs, &labels, Some(&masks)).0;
            let lm = minus.loss_and_grad(&refs, &labels, Some(&masks)).0;
            let numeric = (lp - lm) / (2.0 * f64::from(eps));
            let err =
                (numeric - f64::from(gi)).abs() / (1e-2 + numeric.abs().max(f64::from(gi).abs()));
            worst = worst.max(err);
            assert!(err < 2e-2, "param {i}: analytic {gi} numeric {numeric}");
        }
        assert!(worst < 2e-2);
    }

    #[test]
    fn switcher_mil_learns_a_separable_problem_deterministically() {
        let din = 8;
        // Class 0 bags contain one instance along +e0, class 1 along +e1; the rest is noise.
        let mut data = bags(8, 6, din, 3);
        for (b, bag) in data.iter_mut().enumerate() {
            bag[2 * din + (b % 2)] = 3.0;
        }
        let refs: Vec<&[f32]> = data.iter().map(Vec::as_slice).collect();
        let labels: Vec<usize> = (0..8).map(|b| b % 2).collect();
        let cfg = MilConfig {
            hidden: 8,
            lr: 1e-2,
            epochs: 300,
            ..MilConfig::default()
        };
        let (m1, loss) = MilModel::train(&refs, &labels, din, 2, &cfg, 5);
        let (m2, _) = MilModel::train(&refs, &labels, din, 2, &cfg, 5);
        assert_eq!(m1, m2);
        assert!(loss < 0.3, "loss {loss}");
        for (bag, &y) in refs.iter().zip(&labels) {
            assert_eq!(m1.classify(bag).0, y);
        }
        let (m3, _) = MilModel::train(&refs, &labels, din, 2, &cfg, 6);
        assert_ne!(m1, m3);
    }
}
