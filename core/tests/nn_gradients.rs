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
    check_against_candle(EnsembleSpec { input: 5, hidden: vec![7, 6], outputs: vec![3, 4, 2] }, 11);
}

#[test]
fn a_lone_member_trained_in_two_halves_matches_candle_autograd() {
    // A lone member's batch of at least 2 x 1024 rows trains as two halves whose
    // gradients are summed (an odd count: the halves differ by a row).
    check_against_candle(EnsembleSpec { input: 5, hidden: vec![7, 6], outputs: vec![4] }, 2 * 1024 + 7);
}

fn check_against_candle(spec: EnsembleSpec, rows: usize) {
    let net = Ensemble::new(spec.clone(), 7);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let x: Vec<f32> = (0..rows * spec.input).map(|_| rng.random_range(-2.0f32..2.0)).collect();
    let width: usize = spec.outputs.iter().sum();
    // Loss = sum(out * probe), so dL/dout = probe.
    let probe: Vec<f32> = (0..rows * width).map(|_| rng.random_range(-1.0f32..1.0)).collect();

    let mut ws = Workspace::default();
    let mut grads = vec![0.0; net.params().len()];
    let offsets: Vec<usize> = spec.outputs.iter().scan(0, |at, &n| Some(std::mem::replace(at, *at + n))).collect();
    net.forward_backward(&x, rows, &mut ws, &mut grads, |k, block, _out, d_out| {
        let n = spec.outputs[k];
        for (local, i) in block.enumerate() {
            d_out[local * n..(local + 1) * n].copy_from_slice(&probe[i * width + offsets[k]..i * width + offsets[k] + n]);
        }
    });
    // Our outputs, per member [rows, n_k], concatenated by row like candle's cat.
    let ours_out: Vec<f32> = (0..rows)
        .flat_map(|i| {
            (0..spec.outputs.len())
                .flat_map(|k| ws.output(k)[i * spec.outputs[k]..(i + 1) * spec.outputs[k]].to_vec())
                .collect::<Vec<_>>()
        })
        .collect();

    // Rebuild each member in candle from the documented flat layout: member by
    // member, each layer's [out, in] weight followed by its bias.
    let dev = Device::Cpu;
    let p = net.params();
    let k = spec.outputs.len();
    let mut members: Vec<Vec<(Var, Var, usize, usize)>> = Vec::new(); // [member][layer] (w, b, w_off, b_off)
    let mut off = 0;
    for m in 0..k {
        assert_eq!(net.member_params(m).start, off);
        let widths: Vec<usize> =
            std::iter::once(spec.input).chain(spec.hidden.iter().copied()).chain([spec.outputs[m]]).collect();
        let mut layers = Vec::new();
        for pair in widths.windows(2) {
            let (fan_in, o) = (pair[0], pair[1]);
            let w = Var::from_tensor(&Tensor::from_slice(&p[off..off + o * fan_in], (o, fan_in), &dev).unwrap()).unwrap();
            let b_off = off + o * fan_in;
            let b = Var::from_tensor(&Tensor::from_slice(&p[b_off..b_off + o], o, &dev).unwrap()).unwrap();
            layers.push((w, b, off, b_off));
            off = b_off + o;
        }
        members.push(layers);
    }
    assert_eq!(off, p.len(), "layout covers every parameter");

    let xt = Tensor::from_slice(&x, (rows, spec.input), &dev).unwrap();
    let probe_t = Tensor::from_slice(&probe, (rows, width), &dev).unwrap();
    let mut member_outs = Vec::new();
    for layers in &members {
        let mut h = xt.clone();
        for (l, (w, b, _, _)) in layers.iter().enumerate() {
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
    for (m, layers) in members.iter().enumerate() {
        for (l, (w, b, w_off, b_off)) in layers.iter().enumerate() {
            let gw = store.get(w.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let gb = store.get(b.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
            close(&grads[*w_off..*w_off + gw.len()], &gw, &format!("member {m} layer {l} weight grad"));
            close(&grads[*b_off..*b_off + gb.len()], &gb, &format!("member {m} layer {l} bias grad"));
        }
    }
}

#[test]
fn one_member_forward_matches_the_ensemble_pass() {
    let spec = EnsembleSpec { input: 9, hidden: vec![33, 17], outputs: vec![2, 5, 3, 8] };
    let net = Ensemble::new(spec.clone(), 3);
    let rows = 300;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let x: Vec<f32> = (0..rows * spec.input).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let mut full = Workspace::default();
    net.forward(&x, rows, 0..4, &mut full);
    for k in 0..4 {
        // Alone, a member's matmuls use every thread: same values as in the ensemble pass.
        let mut one = Workspace::default();
        net.forward(&x, rows, k..k + 1, &mut one);
        close(one.output(k), full.output(k), &format!("member {k}"));
    }
}

#[test]
fn same_seed_same_network_other_seed_other_network() {
    let spec = EnsembleSpec { input: 4, hidden: vec![8], outputs: vec![3] };
    assert_eq!(Ensemble::new(spec.clone(), 5).params(), Ensemble::new(spec.clone(), 5).params());
    assert_ne!(Ensemble::new(spec.clone(), 5).params(), Ensemble::new(spec, 6).params());
}
