//! Geometry shared by cameras, camera paths, USD transforms and the kD-tree:
//! fixed-size vectors as `[f64; N]`, 4×4 matrices and where a view looks
//! from.
//!
//! Vectors are plain arrays so that scene files, USD values and the render
//! core exchange them without conversion; the functions are generic over the
//! length (3 for positions, other lengths for camera-path channels).
//! Matrices follow USD (GfMatrix4d): row vectors, `p' = p · M`, the
//! translation in the last row.

/// A position or direction in dataset units.
pub type V3 = [f64; 3];

/// A 4×4 matrix, row-major, row-vector convention (`p' = p · M`).
pub type M4 = [[f64; 4]; 4];

/// The 4×4 identity.
pub const IDENTITY: M4 = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

/// `a + b`.
pub fn add<const N: usize>(a: [f64; N], b: [f64; N]) -> [f64; N] {
    std::array::from_fn(|i| a[i] + b[i])
}

/// `a − b`.
pub fn sub<const N: usize>(a: [f64; N], b: [f64; N]) -> [f64; N] {
    std::array::from_fn(|i| a[i] - b[i])
}

/// `a · s`.
pub fn scale<const N: usize>(a: [f64; N], s: f64) -> [f64; N] {
    a.map(|x| x * s)
}

/// The dot product.
pub fn dot<const N: usize>(a: [f64; N], b: [f64; N]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The cross product `a × b`.
pub fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// The Euclidean length.
pub fn norm<const N: usize>(a: [f64; N]) -> f64 {
    dot(a, a).sqrt()
}

/// `a` scaled to unit length (non-finite for a zero vector).
pub fn normalize<const N: usize>(a: [f64; N]) -> [f64; N] {
    scale(a, 1.0 / norm(a))
}

/// The matrix product `a · b`.
pub fn mul(a: &M4, b: &M4) -> M4 {
    let mut out = [[0.0; 4]; 4];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[r][k] * b[k][c]).sum();
        }
    }
    out
}

/// Inverse by Gauss–Jordan elimination with partial pivoting; `None` when
/// singular.
pub fn inverse(m: &M4) -> Option<M4> {
    let mut a = *m;
    let mut inv = IDENTITY;
    for col in 0..4 {
        let pivot = (col..4).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, pivot);
        inv.swap(col, pivot);
        let p = a[col][col];
        for c in 0..4 {
            a[col][c] /= p;
            inv[col][c] /= p;
        }
        for r in 0..4 {
            if r != col {
                let f = a[r][col];
                for c in 0..4 {
                    a[r][c] -= f * a[col][c];
                    inv[r][c] -= f * inv[col][c];
                }
            }
        }
    }
    Some(inv)
}

/// Where a view looks from, for visibility ordering.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum View {
    /// A viewpoint (perspective and other central projections).
    Point(V3),
    /// Parallel rays travelling along this direction (planar lens).
    Direction(V3),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vectors_and_matrices() {
        assert_eq!(cross([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
        assert_eq!(norm([3.0, 4.0]), 5.0);
        assert_eq!(sub(add([1.0, 2.0, 3.0], [1.0; 3]), [1.0; 3]), [1.0, 2.0, 3.0]);
        let m = [[2.0, 0.0, 0.0, 0.0], [0.0, 4.0, 0.0, 0.0], [1.0, 0.0, 1.0, 0.0], [5.0, 6.0, 7.0, 1.0]];
        let p = mul(&m, &inverse(&m).unwrap());
        for (r, row) in p.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((v - IDENTITY[r][c]).abs() < 1e-12, "{p:?}");
            }
        }
        assert!(inverse(&[[0.0; 4]; 4]).is_none());
    }
}
