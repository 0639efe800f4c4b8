//! The xformOp stack of a prim and its ancestors → a local-to-world matrix.
//!
//! openusd 0.6 composes a prim's own `xformOpOrder` but silently treats ops
//! it does not know (or ops without a value) as the identity, and has no
//! local-to-world walk; a camera that silently lands somewhere else is the
//! worst failure a layout import can have, so this module composes the
//! stack itself and refuses what it cannot evaluate.
//!
//! Matrices follow USD (GfMatrix4d): row vectors, `p_parent = p · M`, the
//! translation in the last row. For `xformOpOrder = [a, b, c]` the local
//! matrix is `M_c · M_b · M_a` (the last op is applied to a point first);
//! the world matrix is `local · parent_local · … ·` up to the root or the
//! first prim whose order starts with `!resetXformStack!`. Values at a time
//! code come from [`value_at`]: linear between time samples, held outside.

use anyhow::{anyhow, bail, Context};
use openusd::{sdf, usd};

use crate::geom::{inverse, mul, IDENTITY, M4};

fn translation(t: [f64; 3]) -> M4 {
    let mut m = IDENTITY;
    m[3][..3].copy_from_slice(&t);
    m
}

fn scaling(s: [f64; 3]) -> M4 {
    let mut m = IDENTITY;
    for a in 0..3 {
        m[a][a] = s[a];
    }
    m
}

/// Right-handed rotation by `degrees` about axis 0, 1 or 2 (row vectors).
fn rotation(axis: usize, degrees: f64) -> M4 {
    let (s, c) = degrees.to_radians().sin_cos();
    let (i, j) = ((axis + 1) % 3, (axis + 2) % 3);
    let mut m = IDENTITY;
    m[i][i] = c;
    m[i][j] = s;
    m[j][i] = -s;
    m[j][j] = c;
    m
}

/// Rotation matrix (row vectors) of a quaternion `(w, x, y, z)`. As pxr
/// (GfRotation from a quaternion): the angle is `2·acos(w)` and the axis the
/// normalised imaginary part, so a `quatf` that is not exactly unit gives
/// the same matrix as in pxr (normalising all four components instead
/// differs by ~1e-7).
fn quat_matrix([w, x, y, z]: [f64; 4]) -> anyhow::Result<M4> {
    if ![w, x, y, z].iter().all(|v| v.is_finite()) {
        bail!("quaternion ({w}, {x}, {y}, {z}) is not finite");
    }
    let len = (x * x + y * y + z * z).sqrt();
    if len < 1e-10 {
        return Ok(IDENTITY);
    }
    let degrees = 2.0 * w.clamp(-1.0, 1.0).acos().to_degrees();
    let (s, c) = (0.5 * degrees.to_radians()).sin_cos();
    let (w, x, y, z) = (c, x / len * s, y / len * s, z / len * s);
    // The transpose of the column-vector rotation matrix.
    Ok([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y), 0.0],
        [2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x), 0.0],
        [2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y), 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ])
}

pub(crate) fn scalar(v: &sdf::Value) -> Option<f64> {
    match v {
        sdf::Value::Double(d) => Some(*d),
        sdf::Value::Float(f) => Some(*f as f64),
        sdf::Value::Half(h) => Some(h.to_f32() as f64),
        sdf::Value::Int(i) => Some(*i as f64),
        sdf::Value::Int64(i) => Some(*i as f64),
        _ => None,
    }
}

fn vec3(v: &sdf::Value) -> Option<[f64; 3]> {
    match v {
        sdf::Value::Vec3d(a) => Some([a.x, a.y, a.z]),
        sdf::Value::Vec3f(a) => Some([a.x as f64, a.y as f64, a.z as f64]),
        sdf::Value::Vec3h(a) => Some([a.x.to_f32() as f64, a.y.to_f32() as f64, a.z.to_f32() as f64]),
        _ => None,
    }
}

fn quat(v: &sdf::Value) -> Option<[f64; 4]> {
    match v {
        sdf::Value::Quatd(q) => Some([q.w, q.x, q.y, q.z]),
        sdf::Value::Quatf(q) => Some([q.w as f64, q.x as f64, q.y as f64, q.z as f64]),
        sdf::Value::Quath(q) => {
            Some([q.w.to_f32() as f64, q.x.to_f32() as f64, q.y.to_f32() as f64, q.z.to_f32() as f64])
        }
        _ => None,
    }
}

fn matrix(v: &sdf::Value) -> Option<M4> {
    match v {
        sdf::Value::Matrix4d(m) => {
            let mut out = [[0.0; 4]; 4];
            for (r, row) in out.iter_mut().enumerate() {
                row.copy_from_slice(&m.0[4 * r..4 * r + 4]);
            }
            Some(out)
        }
        _ => None,
    }
}

/// An attribute's value at time code `time`, interpolated the way USD
/// (pxr) does: held before the first and after the last sample, linear in
/// between with `GfLerp(α, a, b) = (1 − α)·a + α·b`, evaluated in the
/// value's own precision — for `float` vectors each product is rounded to
/// `float` before the sum, which is what pxr computes and what openusd's
/// `a + (b − a)·α` in `f32` does not reproduce (1e-6° of rotation, 1e-8 of
/// a camera matrix). Quaternions use openusd's slerp; types without a lerp
/// are held.
pub fn value_at(stage: &usd::Stage, attr: &sdf::Path, time: f64) -> anyhow::Result<Option<sdf::Value>> {
    use sdf::Value as V;
    let a = stage.attribute(attr.clone());
    let Some((lo, hi)) = a.bracketing_time_samples(usd::TimeCode::new(time))? else {
        return a.get::<sdf::Value>(); // no samples: the default value
    };
    let at = |t: f64| a.get_at::<sdf::Value>(usd::TimeCode::new(t));
    if lo == hi || !(lo < time && time < hi) {
        return at(time);
    }
    let (Some(va), Some(vb)) = (at(lo)?, at(hi)?) else { return at(time) };
    let al = (time - lo) / (hi - lo);
    let f = |x: f32, y: f32| (x as f64 * (1.0 - al)) as f32 + (y as f64 * al) as f32;
    let d = |x: f64, y: f64| (1.0 - al) * x + al * y;
    Ok(Some(match (&va, &vb) {
        (V::Float(x), V::Float(y)) => V::Float(((1.0 - al) * *x as f64 + al * *y as f64) as f32),
        (V::Double(x), V::Double(y)) => V::Double(d(*x, *y)),
        (V::Vec2f(x), V::Vec2f(y)) => V::Vec2f([f(x.x, y.x), f(x.y, y.y)].into()),
        (V::Vec2d(x), V::Vec2d(y)) => V::Vec2d([d(x.x, y.x), d(x.y, y.y)].into()),
        (V::Vec3f(x), V::Vec3f(y)) => V::Vec3f([f(x.x, y.x), f(x.y, y.y), f(x.z, y.z)].into()),
        (V::Vec3d(x), V::Vec3d(y)) => V::Vec3d([d(x.x, y.x), d(x.y, y.y), d(x.z, y.z)].into()),
        (V::Matrix4d(x), V::Matrix4d(y)) => {
            let mut m = x.0;
            for (k, v) in m.iter_mut().enumerate() {
                *v = d(x.0[k], y.0[k]);
            }
            V::Matrix4d(openusd::gf::Matrix4d(m))
        }
        _ => return at(time),
    }))
}

/// The `xformOpOrder` of `prim`, `None` when it authors none.
fn op_order(stage: &usd::Stage, prim: &sdf::Path) -> anyhow::Result<Option<Vec<String>>> {
    let attr = prim.append_property("xformOpOrder")?;
    Ok(match stage.attribute(attr).get::<sdf::Value>()? {
        Some(sdf::Value::TokenVec(v)) => Some(v.into_iter().map(|t| t.as_str().to_string()).collect()),
        Some(sdf::Value::StringVec(v)) => Some(v),
        Some(sdf::Value::TokenListOp(op)) => Some(op.flatten().into_iter().map(|t| t.as_str().to_string()).collect()),
        Some(sdf::Value::StringListOp(op)) => Some(op.flatten()),
        None => None,
        Some(other) => bail!("xformOpOrder of {} is {other:?}; expected token[]", prim.as_str()),
    })
}

/// One op's matrix at `time`.
fn op_matrix(stage: &usd::Stage, prim: &sdf::Path, op: &str, time: f64) -> anyhow::Result<M4> {
    let (invert, name) = match op.strip_prefix("!invert!") {
        Some(n) => (true, n),
        None => (false, op),
    };
    let kind = name
        .strip_prefix("xformOp:")
        .and_then(|k| k.split(':').next())
        .ok_or_else(|| anyhow!("\"{op}\" is not an xformOp name (xformOp:KIND[:SUFFIX])"))?;
    let attr = prim.append_property(name)?;
    let value = value_at(stage, &attr, time)?
        .ok_or_else(|| anyhow!("xformOpOrder lists {name}, but the prim has no value for it"))?;
    let bad = || anyhow!("{name} = {value:?} is not a value this op takes");
    let axis = |c: char| "XYZ".find(c).unwrap();
    let m = match kind {
        "translate" => translation(vec3(&value).ok_or_else(bad)?),
        "scale" => scaling(vec3(&value).ok_or_else(bad)?),
        "translateX" | "translateY" | "translateZ" | "scaleX" | "scaleY" | "scaleZ" => {
            let s = scalar(&value).ok_or_else(bad)?;
            let a = axis(kind.chars().last().unwrap());
            if kind.starts_with("translate") {
                let mut t = [0.0; 3];
                t[a] = s;
                translation(t)
            } else {
                let mut v = [1.0; 3];
                v[a] = s;
                scaling(v)
            }
        }
        "rotateX" | "rotateY" | "rotateZ" => {
            rotation(axis(kind.chars().last().unwrap()), scalar(&value).ok_or_else(bad)?)
        }
        "rotateXYZ" | "rotateXZY" | "rotateYXZ" | "rotateYZX" | "rotateZXY" | "rotateZYX" => {
            let angles = vec3(&value).ok_or_else(bad)?;
            // rotateABC rotates about A first: p · R_A · R_B · R_C.
            kind[6..].chars().fold(IDENTITY, |m, c| mul(&m, &rotation(axis(c), angles[axis(c)])))
        }
        "orient" => quat_matrix(quat(&value).ok_or_else(bad)?)?,
        "transform" => matrix(&value).ok_or_else(bad)?,
        other => bail!(
            "unsupported xformOp kind \"{other}\" ({name}); supported: translate[X|Y|Z], scale[X|Y|Z], \
             rotateX/Y/Z, rotateXYZ and the other five Euler orders, orient, transform"
        ),
    };
    if invert {
        inverse(&m).ok_or_else(|| anyhow!("{op}: the matrix of {name} is singular and cannot be inverted"))
    } else {
        Ok(m)
    }
}

/// A prim's local-to-parent matrix at `time`, and whether it resets the
/// transform stack (ignores its parents).
pub fn local_to_parent(stage: &usd::Stage, prim: &sdf::Path, time: f64) -> anyhow::Result<(M4, bool)> {
    let Some(order) = op_order(stage, prim)? else { return Ok((IDENTITY, false)) };
    let mut m = IDENTITY;
    let mut reset = false;
    for (i, op) in order.iter().enumerate() {
        if op == "!resetXformStack!" {
            if i != 0 {
                bail!("{}: !resetXformStack! must be the first entry of xformOpOrder (it is entry {i})", prim.as_str());
            }
            reset = true;
            continue;
        }
        let om = op_matrix(stage, prim, op, time).with_context(|| format!("prim {}", prim.as_str()))?;
        m = mul(&om, &m);
    }
    Ok((m, reset))
}

/// The prim's local-to-world matrix at `time` (stage units).
pub fn local_to_world(stage: &usd::Stage, prim: &sdf::Path, time: f64) -> anyhow::Result<M4> {
    let mut m = IDENTITY;
    let mut at = Some(prim.clone());
    while let Some(p) = at {
        if p.as_str() == "/" || p.as_str().is_empty() {
            break;
        }
        let (local, reset) = local_to_parent(stage, &p, time)?;
        m = mul(&m, &local);
        if reset {
            break;
        }
        at = p.parent();
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_are_right_handed_and_inverse_inverts() {
        // +X turned 90° about +Z is +Y (row vectors: p · R).
        let r = rotation(2, 90.0);
        let p = [1.0, 0.0, 0.0, 1.0];
        let q: Vec<f64> = (0..4).map(|c| (0..4).map(|k| p[k] * r[k][c]).sum()).collect();
        assert!((q[0]).abs() < 1e-15 && (q[1] - 1.0).abs() < 1e-15);
        // The quaternion of 90° about Z gives the same matrix.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let qm = quat_matrix([h, 0.0, 0.0, h]).unwrap();
        for (a, b) in qm.iter().flatten().zip(r.iter().flatten()) {
            assert!((a - b).abs() < 1e-15);
        }
        let m = mul(&mul(&scaling([2.0, 3.0, 4.0]), &rotation(0, 30.0)), &translation([1.0, 2.0, 3.0]));
        let i = mul(&m, &inverse(&m).unwrap());
        for (a, b) in i.iter().flatten().zip(IDENTITY.iter().flatten()) {
            assert!((a - b).abs() < 1e-14);
        }
    }
}
