//! The one dense linear solver the methods need: small systems (GDRC's lattice fit,
//! a handful of unknowns; SR's confusion-matrix inverse, one unknown per bin).

/// Solves `a x = b` for the `m` right-hand sides in the columns of `b`
/// (`a`: `n x n` row-major; `b`: `n x m` row-major, overwritten by `x`) by
/// Gaussian elimination with partial pivoting and back substitution.
/// Returns false, with `b` in an unspecified state, when a pivot falls below
/// `min_pivot` in magnitude (singular, or too near it for the caller).
pub(crate) fn solve_in_place(mut a: Vec<f64>, n: usize, b: &mut [f64], m: usize, min_pivot: f64) -> bool {
    debug_assert!(a.len() == n * n && b.len() == n * m, "shapes");
    for col in 0..n {
        let pivot = (col..n).max_by(|&p, &q| a[p * n + col].abs().total_cmp(&a[q * n + col].abs())).expect("col < n");
        if a[pivot * n + col].abs() < min_pivot {
            return false;
        }
        for c in 0..n {
            a.swap(col * n + c, pivot * n + c);
        }
        for c in 0..m {
            b.swap(col * m + c, pivot * m + c);
        }
        for r in col + 1..n {
            let f = a[r * n + col] / a[col * n + col];
            for c in col..n {
                a[r * n + c] -= f * a[col * n + c];
            }
            for c in 0..m {
                b[r * m + c] -= f * b[col * m + c];
            }
        }
    }
    for r in (0..n).rev() {
        for c in 0..m {
            let s: f64 = (r + 1..n).map(|k| a[r * n + k] * b[k * m + c]).sum();
            b[r * m + c] = (b[r * m + c] - s) / a[r * n + r];
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_system_that_needs_a_pivot_and_refuses_a_singular_one() {
        // The first pivot is 0: without the row swap this divides by zero.
        let a = vec![0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 2.0, 0.0, 3.0];
        let x = [1.0, -2.0, 3.0];
        let mut b: Vec<f64> = (0..3).map(|r| (0..3).map(|c| a[r * 3 + c] * x[c]).sum()).collect();
        assert!(solve_in_place(a, 3, &mut b, 1, 1e-12));
        for (got, want) in b.iter().zip(x) {
            assert!((got - want).abs() < 1e-12, "{b:?}");
        }
        let mut b = vec![1.0, 2.0];
        assert!(!solve_in_place(vec![1.0, 2.0, 2.0, 4.0], 2, &mut b, 1, 1e-12));
    }

    #[test]
    fn with_the_identity_on_the_right_it_inverts() {
        let a = vec![4.0, 7.0, 2.0, 6.0];
        let mut inv = vec![1.0, 0.0, 0.0, 1.0];
        assert!(solve_in_place(a.clone(), 2, &mut inv, 2, 1e-12));
        let want = [0.6, -0.7, -0.2, 0.4];
        for (got, want) in inv.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{inv:?}");
        }
    }
}
