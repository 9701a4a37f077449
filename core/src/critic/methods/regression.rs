//! RE (Romoff et al. 2018): a regression critic fitted to the observed reward by
//! MSE; the corrected reward is its prediction.

use crate::nn::{Adam, Ensemble, EnsembleSpec, Workspace};

#[derive(Clone, Debug)]
pub struct Regressor {
    pub(crate) net: Ensemble,
    pub(crate) adam: Adam,
    pub(crate) steps: u32,
    /// MSE on the latest round's samples, after training.
    pub(crate) loss: Option<f64>,
}

impl Regressor {
    pub fn new(input: usize, hidden: Vec<usize>, lr: f32, steps: u32, seed: u64) -> Self {
        let net = Ensemble::new(EnsembleSpec { input, hidden, outputs: vec![1] }, seed);
        let adam = Adam::new(net.params().len(), lr);
        Regressor { net, adam, steps, loss: None }
    }

    /// Trains on the round, returns the predictions for its samples; `None` when
    /// `stop` was set between two steps (the regressor is then partly trained).
    pub fn fit_round(&mut self, x: &[f32], rewards: &[f32], stop: &dyn Fn() -> bool) -> Option<Vec<f32>> {
        let rows = rewards.len();
        let mut ws = Workspace::default();
        let mut grads = vec![0.0f32; self.net.params().len()];
        let scale = 2.0 / rows as f32;
        for _ in 0..self.steps {
            if stop() {
                return None;
            }
            self.net.forward_backward(x, rows, &mut ws, &mut grads, |_, block, pred, d_out| {
                for ((g, p), r) in d_out.iter_mut().zip(pred).zip(&rewards[block]) {
                    *g = scale * (p - r);
                }
            });
            self.adam.step(self.net.params_mut(), &grads);
        }
        let pred = self.predict(x, rows);
        self.loss = Some(pred.iter().zip(rewards).map(|(p, r)| ((p - r) as f64).powi(2)).sum::<f64>() / rows as f64);
        Some(pred)
    }

    pub fn predict(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let mut ws = Workspace::default();
        self.net.forward(x, rows, 0..1, &mut ws);
        ws.output(0).to_vec()
    }
}
