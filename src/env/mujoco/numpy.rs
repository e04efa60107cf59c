//! NumPy's float64 summation order, so reward terms are the same bits as Gymnasium's.
//!
//! `np.sum(x)` over a contiguous float64 array starts from the identity `0.0` and adds NumPy's
//! pairwise sum of all elements: fewer than 8 elements are added left to right; up to 128 use
//! eight interleaved partial sums combined as `((r0+r1)+(r2+r3))+((r4+r5)+(r6+r7))`, then the
//! remainder left to right; longer arrays split in two (the first half a multiple of 8).

/// Block length below which NumPy's pairwise sum stops recursing.
const PW_BLOCKSIZE: usize = 128;

/// `np.sum` of `n` values given by `x(i)`, in NumPy's order.
pub(crate) fn np_sum(n: usize, x: &impl Fn(usize) -> f64) -> f64 {
    0.0 + pairwise(0.0, 0, n, x)
}

/// NumPy's pairwise sum of `x(start..start + n)` in the arithmetic of `T` (float64 or float32
/// arrays); `zero` is `T`'s `0.0`.
fn pairwise<T>(zero: T, start: usize, n: usize, x: &impl Fn(usize) -> T) -> T
where
    T: Copy + std::ops::Add<Output = T> + std::ops::AddAssign,
{
    if n < 8 {
        let mut res = zero;
        for i in 0..n {
            res += x(start + i);
        }
        res
    } else if n <= PW_BLOCKSIZE {
        let mut r = [zero; 8];
        for (j, rj) in r.iter_mut().enumerate() {
            *rj = x(start + j);
        }
        let mut i = 8;
        while i < n - n % 8 {
            for (j, rj) in r.iter_mut().enumerate() {
                *rj += x(start + i + j);
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        while i < n {
            res += x(start + i);
            i += 1;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise(zero, start, n2, x) + pairwise(zero, start + n2, n - n2, x)
    }
}

/// `np.sum(np.square(a))`.
pub(crate) fn np_sum_squares(a: &[f64]) -> f64 {
    np_sum(a.len(), &|i| a[i] * a[i])
}

/// `np.sum(np.square(a))` of a float32 array (`a` holds its values widened): squares, partial
/// sums and the result in f32, in the same pairwise order as [`np_sum`].
pub(crate) fn np_sum_squares_f32(a: &[f64]) -> f32 {
    let sq = |i: usize| {
        let v = a[i] as f32;
        v * v
    };
    0.0f32 + pairwise(0.0f32, 0, a.len(), &sq)
}

/// Gymnasium's control cost `weight * np.sum(np.square(action))`. With a float32 action (the
/// dtype of Gymnasium's action spaces) NumPy computes it in float32 — NEP 50 casts the Python
/// float `weight` to float32 — so `f32_actions` follows that arithmetic and returns the
/// float32 result widened; otherwise all in f64.
pub(crate) fn ctrl_cost(weight: f64, action: &[f64], f32_actions: bool) -> f64 {
    if f32_actions {
        f64::from((weight as f32) * np_sum_squares_f32(action))
    } else {
        weight * np_sum_squares(action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_sums_run_left_to_right() {
        // 1e16 + 1 + 1 rounds each 1 away when added left to right (ulp(1e16) = 2).
        let a = [1e16, 1.0, 1.0];
        assert_eq!(np_sum(3, &|i| a[i]), 1e16);
    }

    #[test]
    fn eight_values_use_the_pairwise_tree() {
        // The tree adds the two ones together (2, exact) before meeting 1e16: 1e16 + 2, where
        // left to right would lose each one (ulp(1e16) = 2, ties to even).
        let a = [1e16, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0];
        let tree = ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
        assert_eq!(np_sum(8, &|i| a[i]), tree);
        assert_eq!(tree, 1e16 + 2.0);
        assert_eq!(a.iter().fold(0.0, |s, v| s + v), 1e16);
    }

    #[test]
    fn long_sums_equal_the_exact_total_of_small_integers() {
        let n = 1000;
        let exact = (n * (n - 1) / 2) as f64;
        assert_eq!(np_sum(n, &|i| i as f64), exact);
    }
}
