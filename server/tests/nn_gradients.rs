//! The hand-written forward/backward pass of the ensemble against candle's
//! autograd on the same parameters (a reference implementation of the same math).

use candle_core::{Device, Tensor, Var};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reward_critic::nn::{Ensemble, EnsembleSpec, Workspace};

fn close(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: length");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= 1e-4 + 1e-3 * y.abs(), "{what}[{i}]: ours {x}, candle {y}");
    }
}

#[test]
fn forward_and_gradients_match_candle_autograd() {
    let spec = EnsembleSpec { input: 5, hidden: vec![7, 6], outputs: vec![3, 4, 2] };
    let net = Ensemble::new(spec.clone(), 7);
    let rows = 11;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let x: Vec<f32> = (0..rows * spec.input).map(|_| rng.random_range(-2.0f32..2.0)).collect();
    let width: usize = spec.outputs.iter().sum();
    // Loss = sum(out * probe), so dL/dout = probe.
    let probe: Vec<f32> = (0..rows * width).map(|_| rng.random_range(-1.0f32..1.0)).collect();

    let mut ws = Workspace::default();
    net.forward(&x, rows, 0..3, &mut ws);
    let ours_out = ws.outputs().to_vec();
    let mut grads = vec![0.0; net.params().len()];
    net.backward(&x, &probe, &mut ws, &mut grads);

    // Rebuild each member in candle from the documented flat layout: layer by
    // layer, every member's [out, in] weight, then every member's bias.
    let dev = Device::Cpu;
    let p = net.params();
    let k = spec.outputs.len();
    let mut layers: Vec<Vec<(Var, Var, usize, usize)>> = Vec::new(); // [layer][member] (w, b, w_off, b_off)
    let mut off = 0;
    for l in 0..=spec.hidden.len() {
        let fan_in = if l == 0 { spec.input } else { spec.hidden[l - 1] };
        let outs: Vec<usize> = if l < spec.hidden.len() { vec![spec.hidden[l]; k] } else { spec.outputs.clone() };
        let mut w_offs = Vec::new();
        for &o in &outs {
            w_offs.push(off);
            off += o * fan_in;
        }
        let mut layer = Vec::new();
        for (m, &o) in outs.iter().enumerate() {
            let w = Var::from_tensor(&Tensor::from_slice(&p[w_offs[m]..w_offs[m] + o * fan_in], (o, fan_in), &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&Tensor::from_slice(&p[off..off + o], o, &dev).unwrap()).unwrap();
            layer.push((w, b, w_offs[m], off));
            off += o;
        }
        layers.push(layer);
    }
    assert_eq!(off, p.len(), "layout covers every parameter");

    let xt = Tensor::from_slice(&x, (rows, spec.input), &dev).unwrap();
    let probe_t = Tensor::from_slice(&probe, (rows, width), &dev).unwrap();
    let mut member_outs = Vec::new();
    for m in 0..k {
        let mut h = xt.clone();
        for (l, layer) in layers.iter().enumerate() {
            let (w, b, _, _) = &layer[m];
            h = h.matmul(&w.as_tensor().t().unwrap()).unwrap().broadcast_add(b.as_tensor()).unwrap();
            if l < spec.hidden.len() {
                h = h.tanh().unwrap();
            }
        }
        member_outs.push(h);
    }
    let out = Tensor::cat(&member_outs, 1).unwrap();
    close(&ours_out, &out.flatten_all().unwrap().to_vec1::<f32>().unwrap(), "outputs");

    let loss = (out * probe_t).unwrap().sum_all().unwrap();
    let store = loss.backward().unwrap();
    for (l, layer) in layers.iter().enumerate() {
        for (m, (w, b, w_off, b_off)) in layer.iter().enumerate() {
            let gw = store.get(w.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let gb = store.get(b.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
            close(&grads[*w_off..*w_off + gw.len()], &gw, &format!("layer {l} member {m} weight grad"));
            close(&grads[*b_off..*b_off + gb.len()], &gb, &format!("layer {l} member {m} bias grad"));
        }
    }
}

#[test]
fn one_member_forward_matches_its_columns_of_the_full_pass() {
    let spec = EnsembleSpec { input: 9, hidden: vec![33, 17], outputs: vec![2, 5, 3, 8] };
    let net = Ensemble::new(spec.clone(), 3);
    let rows = 300;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let x: Vec<f32> = (0..rows * spec.input).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let mut full = Workspace::default();
    net.forward(&x, rows, 0..4, &mut full);
    let width: usize = spec.outputs.iter().sum();
    for k in 0..4 {
        let mut one = Workspace::default();
        net.forward(&x, rows, k..k + 1, &mut one);
        let cols = net.output_columns(&(0..4), k);
        let from_full: Vec<f32> = full.outputs().chunks(width).flat_map(|r| r[cols.clone()].to_vec()).collect();
        close(one.outputs(), &from_full, &format!("member {k}"));
    }
}

#[test]
fn same_seed_same_network_other_seed_other_network() {
    let spec = EnsembleSpec { input: 4, hidden: vec![8], outputs: vec![3] };
    assert_eq!(Ensemble::new(spec.clone(), 5).params(), Ensemble::new(spec.clone(), 5).params());
    assert_ne!(Ensemble::new(spec.clone(), 5).params(), Ensemble::new(spec, 6).params());
}
