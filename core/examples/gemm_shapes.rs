//! GFLOP/s of `gemm` on the matmul shapes of a GDRC training step (4000 rows,
//! 256 hidden), single- and two-threaded, row-major and transposed operands.
//! `cargo run --release --example gemm_shapes`
use std::time::Instant;

fn run(name: &str, m: usize, n: usize, k: usize, lhs_t: bool, rhs_t: bool, par: gemm::Parallelism) {
    run_dst(name, m, n, k, lhs_t, rhs_t, false, par)
}

#[allow(clippy::too_many_arguments)]
fn run_dst(name: &str, m: usize, n: usize, k: usize, lhs_t: bool, rhs_t: bool, dst_t: bool, par: gemm::Parallelism) {
    let mut seed = 12345u32;
    let mut next = || {
        seed = seed.wrapping_mul(1664525).wrapping_add(1013904223);
        (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    };
    let a: Vec<f32> = (0..m * k).map(|_| next()).collect();
    let b: Vec<f32> = (0..k * n).map(|_| next()).collect();
    let mut c = vec![0.0f32; m * n];
    let (lcs, lrs) = if lhs_t { (m as isize, 1) } else { (1, k as isize) };
    let (rcs, rrs) = if rhs_t { (k as isize, 1) } else { (1, n as isize) };
    let reps = 20;
    let mut times = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                if dst_t { m as isize } else { 1 },
                if dst_t { 1 } else { n as isize },
                false,
                a.as_ptr(),
                lcs,
                lrs,
                b.as_ptr(),
                rcs,
                rrs,
                0.0,
                1.0,
                false,
                false,
                false,
                par,
            );
        }
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let best = times[reps / 2];
    println!("{name:28} {m:5}x{n:5}x{k:5} {:7.1} GFLOP/s (median of 20)", 2.0 * (m * n * k) as f64 / best / 1e9);
}

fn main() {
    for (label, par) in [("1 thread", gemm::Parallelism::None), ("2 threads", gemm::Parallelism::Rayon(2))] {
        println!("-- {label}");
        run("fwd hidden", 4000, 256, 256, false, true, par);
        run("bwd dH = dZ W", 4000, 256, 256, false, false, par);
        run("bwd dW = dZ^T H", 256, 256, 4000, true, false, par);
        run("fwd layer0 all", 4000, 2304, 22, false, true, par);
        run("bwd dW0 all", 2304, 22, 4000, true, false, par);
        run("half rows fwd", 2000, 256, 256, false, true, par);
        run_dst("dW^T = H^T dZ (dst col-major)", 256, 256, 4000, true, false, true, par);
        run("dW0^T = X^T dZ0", 22, 2304, 4000, true, false, par);
    }
    println!("-- two single-threaded gemms at once");
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                run("fwd hidden", 4000, 256, 256, false, true, gemm::Parallelism::None);
                run("bwd dW = dZ^T H", 256, 256, 4000, true, false, gemm::Parallelism::None);
            });
        }
    });
}
