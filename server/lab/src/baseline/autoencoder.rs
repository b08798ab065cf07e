//! A fully connected autoencoder, the image compressor of the AEGP baseline ([`super::aegp`]),
//! with hand-written backpropagation:
//!
//! ```text
//! h = tanh(W₁ x + b₁),  z = W₂ h + b₂  (the latent code),
//! h' = tanh(W₃ z + b₃), x̂ = σ(W₄ h' + b₄),  loss = mean over pixels and images of (x̂ − x)²
//! ```
//!
//! Inputs are pixel values in [0, 1], which the sigmoid output can reach; the encoder sees
//! them less the training images' mean (`x` above is centred for `W₁` only), since the
//! images of one window share most of their pixels and that common part would otherwise
//! dominate every hidden unit's input and leave the code almost no signal. Weights start
//! Glorot-uniform from a SplitMix64 seed, biases at zero; training is full batch with Adam
//! (Kingma & Ba 2015). Every sum runs in a fixed order on one thread, so a seed gives
//! bit-identical parameters on every run.

use super::aegp::AegpError;
use seeswitch_switcher::mil::{axpy, dot};
use seeswitch_switcher::rng::SplitMix64;

const ADAM_BETA1: f32 = 0.9;
const ADAM_BETA2: f32 = 0.999;
const ADAM_EPS: f32 = 1e-8;

/// The autoencoder's sizes and training schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutoencoderConfig {
    /// Units of each of the two hidden layers (encoder and decoder).
    pub hidden: usize,
    /// Size of the latent code.
    pub latent: usize,
    /// Full-batch Adam steps.
    pub epochs: usize,
    /// Adam's step size.
    pub learning_rate: f32,
    /// Seed of the initial weights.
    pub seed: u64,
}

impl Default for AutoencoderConfig {
    /// 64 hidden units, a 16-dimensional code, 300 epochs at learning rate 2·10⁻³: on the
    /// growing-classes windows (≤ 40 images of 32×32 RGB) this takes seconds in a release build
    /// and the loss has flattened by then.
    fn default() -> Self {
        AutoencoderConfig {
            hidden: 64,
            latent: 16,
            epochs: 300,
            learning_rate: 2e-3,
            seed: 0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Activation {
    Tanh,
    Linear,
    Sigmoid,
}

impl Activation {
    fn apply(self, z: f32) -> f32 {
        match self {
            Activation::Tanh => z.tanh(),
            Activation::Linear => z,
            Activation::Sigmoid => 1.0 / (1.0 + (-z).exp()),
        }
    }

    /// The derivative, written in terms of the activation's output `a`.
    fn derivative(self, a: f32) -> f32 {
        match self {
            Activation::Tanh => 1.0 - a * a,
            Activation::Linear => 1.0,
            Activation::Sigmoid => a * (1.0 - a),
        }
    }
}

/// One dense layer; `params` holds the `outputs × inputs` weights row-major, then the biases.
#[derive(Clone, Debug, PartialEq)]
struct Dense {
    inputs: usize,
    outputs: usize,
    activation: Activation,
    params: Vec<f32>,
}

impl Dense {
    fn new(inputs: usize, outputs: usize, activation: Activation, rng: &mut SplitMix64) -> Dense {
        let limit = (6.0 / (inputs + outputs) as f32).sqrt();
        let mut params: Vec<f32> = (0..inputs * outputs)
            .map(|_| rng.symmetric(limit))
            .collect();
        params.resize(inputs * outputs + outputs, 0.0);
        Dense {
            inputs,
            outputs,
            activation,
            params,
        }
    }

    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let (w, b) = self.params.split_at(self.inputs * self.outputs);
        w.chunks_exact(self.inputs)
            .zip(b)
            .map(|(row, b)| self.activation.apply(dot(row, x) + b))
            .collect()
    }

    /// Adds this sample's gradient to `grad` (laid out like `params`) given the layer's input
    /// `x`, output `a` and the loss's gradient `da` with respect to `a`; returns the gradient
    /// with respect to `x` when `want_input` (the first layer needs none).
    fn backward(
        &self,
        x: &[f32],
        a: &[f32],
        da: &[f32],
        grad: &mut [f32],
        want_input: bool,
    ) -> Vec<f32> {
        let n_w = self.inputs * self.outputs;
        let mut dx = if want_input {
            vec![0f32; self.inputs]
        } else {
            Vec::new()
        };
        for o in 0..self.outputs {
            let dz = da[o] * self.activation.derivative(a[o]);
            grad[n_w + o] += dz;
            let row = o * self.inputs..(o + 1) * self.inputs;
            axpy(&mut grad[row.clone()], dz, x);
            if want_input {
                axpy(&mut dx, dz, &self.params[row]);
            }
        }
        dx
    }
}

/// Adam's moment estimates for one parameter vector.
#[derive(Clone, Debug)]
struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Adam {
    fn new(len: usize) -> Adam {
        Adam {
            m: vec![0.0; len],
            v: vec![0.0; len],
        }
    }

    /// Step `t` (from 1) of Adam with bias-corrected moments.
    fn step(&mut self, params: &mut [f32], grad: &[f32], lr: f32, t: i32) {
        let c1 = 1.0 - ADAM_BETA1.powi(t);
        let c2 = 1.0 - ADAM_BETA2.powi(t);
        for i in 0..params.len() {
            let g = grad[i];
            self.m[i] = ADAM_BETA1 * self.m[i] + (1.0 - ADAM_BETA1) * g;
            self.v[i] = ADAM_BETA2 * self.v[i] + (1.0 - ADAM_BETA2) * g * g;
            params[i] -= lr * (self.m[i] / c1) / ((self.v[i] / c2).sqrt() + ADAM_EPS);
        }
    }
}

/// A trained autoencoder: encoder (input → hidden → latent), decoder (latent → hidden → input).
#[derive(Clone, Debug, PartialEq)]
pub struct Autoencoder {
    /// Per input value, its mean over the training data, subtracted before the encoder.
    mean: Vec<f32>,
    layers: [Dense; 4],
}

/// Index of the latent layer's output among the layers.
const LATENT_LAYER: usize = 1;

impl Autoencoder {
    /// Trains on `data` (every vector of the same length, values in [0, 1]); returns the
    /// model and the loss before each epoch's step (so `losses[0]` is the initial loss).
    pub fn train(
        config: &AutoencoderConfig,
        data: &[Vec<f32>],
    ) -> Result<(Autoencoder, Vec<f32>), AegpError> {
        let input = data.first().map_or(0, Vec::len);
        if input == 0 || config.hidden == 0 || config.latent == 0 {
            return Err(AegpError::Empty);
        }
        if data.iter().any(|d| d.len() != input) {
            return Err(AegpError::InputSizes);
        }
        let mut rng = SplitMix64::new(config.seed);
        let (h, l) = (config.hidden, config.latent);
        let mut mean = vec![0f32; input];
        for x in data {
            axpy(&mut mean, 1.0 / data.len() as f32, x);
        }
        let mut ae = Autoencoder {
            mean,
            layers: [
                Dense::new(input, h, Activation::Tanh, &mut rng),
                Dense::new(h, l, Activation::Linear, &mut rng),
                Dense::new(l, h, Activation::Tanh, &mut rng),
                Dense::new(h, input, Activation::Sigmoid, &mut rng),
            ],
        };
        let mut adam: Vec<Adam> = ae
            .layers
            .iter()
            .map(|d| Adam::new(d.params.len()))
            .collect();
        let mut losses = Vec::with_capacity(config.epochs);
        // d(mean squared error)/dx̂ = 2 (x̂ − x) / (pixels · images).
        let scale = 2.0 / (input * data.len()) as f32;
        for epoch in 0..config.epochs {
            let mut grads: Vec<Vec<f32>> = ae
                .layers
                .iter()
                .map(|d| vec![0.0; d.params.len()])
                .collect();
            let mut loss = 0f64;
            for x in data {
                let acts = ae.activations(x);
                let out = &acts[4];
                let mut da: Vec<f32> = out.iter().zip(x).map(|(y, t)| scale * (y - t)).collect();
                loss += out
                    .iter()
                    .zip(x)
                    .map(|(y, t)| f64::from((y - t) * (y - t)))
                    .sum::<f64>();
                for i in (0..4).rev() {
                    da = ae.layers[i].backward(&acts[i], &acts[i + 1], &da, &mut grads[i], i > 0);
                }
            }
            losses.push((loss / (input * data.len()) as f64) as f32);
            for ((layer, opt), g) in ae.layers.iter_mut().zip(&mut adam).zip(&grads) {
                opt.step(&mut layer.params, g, config.learning_rate, epoch as i32 + 1);
            }
        }
        Ok((ae, losses))
    }

    fn centred(&self, x: &[f32]) -> Vec<f32> {
        x.iter().zip(&self.mean).map(|(v, m)| v - m).collect()
    }

    /// The centred input and every layer's output, in order (5 vectors).
    fn activations(&self, x: &[f32]) -> Vec<Vec<f32>> {
        let mut acts = Vec::with_capacity(5);
        acts.push(self.centred(x));
        for layer in &self.layers {
            let next = layer.forward(acts.last().expect("the input is there"));
            acts.push(next);
        }
        acts
    }

    /// Size of the inputs it was trained on.
    pub fn input_len(&self) -> usize {
        self.mean.len()
    }

    /// The latent code of `x` (`x` must have [`Self::input_len`] values).
    pub fn encode(&self, x: &[f32]) -> Vec<f32> {
        self.layers[..=LATENT_LAYER]
            .iter()
            .fold(self.centred(x), |a, layer| layer.forward(&a))
    }

    /// The reconstruction of `x`.
    pub fn reconstruct(&self, x: &[f32]) -> Vec<f32> {
        self.layers
            .iter()
            .fold(self.centred(x), |a, layer| layer.forward(&a))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Smooth, distinct patterns in [0, 1].
    fn patterns(n: usize, len: usize) -> Vec<Vec<f32>> {
        (0..n)
            .map(|k| {
                (0..len)
                    .map(|i| 0.5 + 0.4 * ((i as f32) * 0.3 * (k + 1) as f32).sin())
                    .collect()
            })
            .collect()
    }

    fn small() -> AutoencoderConfig {
        AutoencoderConfig {
            hidden: 16,
            latent: 3,
            epochs: 300,
            learning_rate: 1e-2,
            seed: 5,
        }
    }

    #[test]
    fn baseline_autoencoder_loss_falls_during_training() {
        let data = patterns(6, 48);
        let (ae, losses) = Autoencoder::train(&small(), &data).unwrap();
        assert_eq!(losses.len(), 300);
        let (first, last) = (losses[0], *losses.last().unwrap());
        assert!(last < 0.1 * first, "{first} → {last}");
        // The trained model reproduces its training data.
        let err: f32 = data
            .iter()
            .map(|x| {
                let y = ae.reconstruct(x);
                x.iter().zip(&y).map(|(a, b)| (a - b).powi(2)).sum::<f32>() / x.len() as f32
            })
            .sum::<f32>()
            / data.len() as f32;
        assert!(err < 2.0 * last, "{err} vs {last}");
        assert_eq!(ae.encode(&data[0]).len(), 3);
        assert_eq!(ae.input_len(), 48);
    }

    #[test]
    fn baseline_autoencoder_is_bit_identical_for_a_seed() {
        let data = patterns(4, 20);
        let cfg = AutoencoderConfig {
            epochs: 20,
            ..small()
        };
        let (a, la) = Autoencoder::train(&cfg, &data).unwrap();
        let (b, lb) = Autoencoder::train(&cfg, &data).unwrap();
        assert_eq!(a, b);
        assert_eq!(la, lb);
        let (c, _) = Autoencoder::train(&AutoencoderConfig { seed: 6, ..cfg }, &data).unwrap();
        assert_ne!(a, c);
    }

    #[test]
    fn baseline_autoencoder_refuses_empty_or_ragged_data() {
        assert!(matches!(
            Autoencoder::train(&small(), &[]),
            Err(AegpError::Empty)
        ));
        assert!(matches!(
            Autoencoder::train(&small(), &[vec![0.5; 4], vec![0.5; 5]]),
            Err(AegpError::InputSizes)
        ));
    }

    #[test]
    fn baseline_dot_matches_a_plain_sum() {
        let a: Vec<f32> = (0..19).map(|i| i as f32 * 0.5).collect();
        let b: Vec<f32> = (0..19).map(|i| 1.0 - i as f32 * 0.25).collect();
        let plain: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - plain).abs() < 1e-3);
    }
}
