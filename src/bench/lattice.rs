//! Blender lattice maps: `lattice_<op>.json` of a benchmark dataset, the map x ↦ x' it applies and
//! its analytic deformation gradient F = ∂x'/∂x.
//!
//! Blender's lattice modifier (`BKE_lattice_deform_data_eval_co`) works with displacements: a
//! point's lattice coordinates (u, v, w) = E⁻¹ (x − origin) over the regular rest grid pick four
//! nodes per axis, i−1 … i+2 with i = ⌊u⌋, with the weights of the axis's interpolation at the
//! fraction u − i (`key_curve_position_weights`), node indices clamped to the lattice, and
//! x' = x + strength · Σₖ wₖ (P1ₖ − P0ₖ). With linear weights this is the trilinear interpolation of
//! the deformed nodes inside the lattice (it reproduces the rest grid exactly), and outside it a
//! point moves with the nearest boundary nodes (the clamped indices). With B-spline weights the
//! rest lattice still maps every point to itself, because only displacements are interpolated.
//!
//! F = I + strength · Σₖ (P1ₖ − P0ₖ) ⊗ ∇wₖ, ∇wₖ = E⁻ᵀ ∇_(u,v,w) wₖ. It is continuous inside a cell
//! and jumps across cell faces for linear weights, so it is evaluated at each Gaussian's centre.
//!
//! Everything is in world coordinates (the frame of the dataset's cameras), in f64. [`parse`] is
//! pure; [`load`] reads the file.

use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3, Mat3, Vec3};
use serde_json::Value;

use crate::exit::{Exit, ExitClass};

/// How one axis of the lattice interpolates (Blender's `interpolation_type_u/v/w`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interpolation {
    /// `KEY_LINEAR`: two nodes per axis, trilinear inside a cell.
    Linear,
    /// `KEY_CARDINAL`: a cardinal spline with Blender's tension 0.71.
    Cardinal,
    /// `KEY_CATMULL_ROM`: the cardinal spline with tension 0.5.
    CatmullRom,
    /// `KEY_BSPLINE` (Blender's default): the uniform cubic B-spline, four nodes per axis.
    BSpline,
}

impl Interpolation {
    /// The interpolation named as Blender's Python API names it (`KEY_LINEAR`, …).
    pub fn from_blender(name: &str) -> Option<Self> {
        match name {
            "KEY_LINEAR" => Some(Self::Linear),
            "KEY_CARDINAL" => Some(Self::Cardinal),
            "KEY_CATMULL_ROM" => Some(Self::CatmullRom),
            "KEY_BSPLINE" => Some(Self::BSpline),
            _ => None,
        }
    }

    /// Blender's name of the interpolation.
    pub fn blender_name(self) -> &'static str {
        match self {
            Self::Linear => "KEY_LINEAR",
            Self::Cardinal => "KEY_CARDINAL",
            Self::CatmullRom => "KEY_CATMULL_ROM",
            Self::BSpline => "KEY_BSPLINE",
        }
    }

    /// Weights of nodes i−1, i, i+1, i+2 at fraction `t` ∈ [0, 1) past node i, and their
    /// derivatives with respect to `t` (Blender's `key_curve_position_weights`).
    pub fn weights(self, t: f64) -> ([f64; 4], [f64; 4]) {
        let (t2, t3) = (t * t, t * t * t);
        match self {
            Self::Linear => ([0.0, 1.0 - t, t, 0.0], [0.0, -1.0, 1.0, 0.0]),
            Self::BSpline => (
                [
                    -t3 / 6.0 + 0.5 * t2 - 0.5 * t + 1.0 / 6.0,
                    0.5 * t3 - t2 + 2.0 / 3.0,
                    -0.5 * t3 + 0.5 * t2 + 0.5 * t + 1.0 / 6.0,
                    t3 / 6.0,
                ],
                [-0.5 * t2 + t - 0.5, 1.5 * t2 - 2.0 * t, -1.5 * t2 + t + 0.5, 0.5 * t2],
            ),
            Self::Cardinal | Self::CatmullRom => {
                let fc = if self == Self::Cardinal { 0.71 } else { 0.5 };
                (
                    [
                        -fc * t3 + 2.0 * fc * t2 - fc * t,
                        (2.0 - fc) * t3 + (fc - 3.0) * t2 + 1.0,
                        (fc - 2.0) * t3 + (3.0 - 2.0 * fc) * t2 + fc * t,
                        fc * t3 - fc * t2,
                    ],
                    [
                        -3.0 * fc * t2 + 4.0 * fc * t - fc,
                        3.0 * (2.0 - fc) * t2 + 2.0 * (fc - 3.0) * t,
                        3.0 * (fc - 2.0) * t2 + 2.0 * (3.0 - 2.0 * fc) * t + fc,
                        3.0 * fc * t2 - 2.0 * fc * t,
                    ],
                )
            }
        }
    }
}

/// A lattice deformation read from `lattice_<op>.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct Lattice {
    /// The operator's name (`op` in the file, else the file name's `<op>`).
    pub op: String,
    /// Nodes along u, v, w.
    pub points: [usize; 3],
    pub interpolation: [Interpolation; 3],
    /// The modifier's strength (`modifier_strength`, 1 when absent).
    pub strength: f64,
    /// World position of rest node (0, 0, 0).
    origin: DVec3,
    /// World → lattice coordinates: (u, v, w) = `to_lattice` · (x − origin), in node spacings.
    to_lattice: DMat3,
    /// World displacement P1 − P0 of every node, index u + nu·(v + nv·w).
    displacements: Vec<DVec3>,
}

/// What is wrong with a lattice file, naming the file and the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LatticeError {
    #[error("cannot read the lattice file `{}`: {message}", path.display())]
    Unreadable { path: PathBuf, message: String },
    #[error("the lattice file `{}` is not valid JSON: {message}", path.display())]
    InvalidJson { path: PathBuf, message: String },
    #[error("the lattice file `{}` has no key `{key}`: {what}", path.display())]
    MissingKey { path: PathBuf, key: &'static str, what: &'static str },
    #[error("the lattice file `{}`: `{key}` {problem}", path.display())]
    BadValue { path: PathBuf, key: &'static str, problem: String },
}

impl ExitClass for LatticeError {
    fn exit(&self) -> Exit {
        Exit::BadInput
    }
}

/// Reads and parses a lattice file.
pub fn load(path: &Path) -> Result<Lattice, LatticeError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| LatticeError::Unreadable { path: path.into(), message: e.to_string() })?;
    parse(path, &text)
}

/// The operator of a lattice file name: `lattice_bend.json` → `bend`.
pub fn op_of_file_name(name: &str) -> Option<&str> {
    name.strip_prefix("lattice_")?.strip_suffix(".json").filter(|op| !op.is_empty())
}

/// Parses the text of a lattice file; `path` names it in messages (and gives the operator when the
/// file has no `op`).
pub fn parse(path: &Path, text: &str) -> Result<Lattice, LatticeError> {
    let root: Value = serde_json::from_str(text)
        .map_err(|e| LatticeError::InvalidJson { path: path.into(), message: e.to_string() })?;
    let bad = |key: &'static str, problem: String| LatticeError::BadValue {
        path: path.into(),
        key,
        problem,
    };
    let get = |key: &'static str, what: &'static str| {
        root.get(key).ok_or(LatticeError::MissingKey { path: path.into(), key, what })
    };

    let op = match root.get("op") {
        Some(Value::String(s)) if !s.is_empty() => s.clone(),
        Some(other) => return Err(bad("op", format!("must be a non-empty string, not {other}"))),
        None => path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(op_of_file_name)
            .unwrap_or("lattice")
            .to_string(),
    };

    let key = "points_uvw";
    let counts = get(key, "the node counts [nu, nv, nw]")?;
    let numbers: Option<Option<Vec<u64>>> =
        counts.as_array().map(|a| a.iter().map(Value::as_u64).collect());
    let points: [usize; 3] = match numbers {
        Some(Some(v)) if v.len() == 3 => {
            [v[0], v[1], v[2]].map(|n| usize::try_from(n).unwrap_or(usize::MAX))
        }
        _ => {
            return Err(bad(
                key,
                format!("must be three whole numbers [nu, nv, nw], not {counts}"),
            ));
        }
    };
    if points.iter().any(|&n| !(2..=1024).contains(&n)) {
        return Err(bad(
            key,
            format!(
                "is {points:?}: every axis needs 2 to 1024 nodes (a flat lattice is not supported)"
            ),
        ));
    }
    let n = points[0] * points[1] * points[2];

    let key = "interpolation_uvw";
    let names = get(key, "the interpolation of each axis, e.g. [\"KEY_LINEAR\", ...]")?;
    let interpolation = match names.as_array().map(|a| a.as_slice()) {
        Some([u, v, w]) => {
            let mut out = [Interpolation::Linear; 3];
            for (slot, value) in out.iter_mut().zip([u, v, w]) {
                *slot = value.as_str().and_then(Interpolation::from_blender).ok_or_else(|| {
                    bad(
                        key,
                        format!(
                            "holds {value}: expected KEY_LINEAR, KEY_CARDINAL, KEY_CATMULL_ROM or \
                             KEY_BSPLINE"
                        ),
                    )
                })?;
            }
            out
        }
        _ => return Err(bad(key, format!("must list three interpolations, not {names}"))),
    };

    let strength = match root.get("modifier_strength") {
        None => 1.0,
        Some(v) => match v.as_f64() {
            Some(s) if s.is_finite() => s,
            _ => return Err(bad("modifier_strength", format!("must be a number, not {v}"))),
        },
    };

    let points_of = |key: &'static str, what: &'static str| -> Result<Vec<DVec3>, LatticeError> {
        let list = get(key, what)?;
        let Some(list) = list.as_array() else {
            return Err(bad(key, "must be a list of [x, y, z] points".into()));
        };
        if list.len() != n {
            return Err(bad(
                key,
                format!("holds {} points, but `points_uvw` {points:?} needs {n}", list.len()),
            ));
        }
        list.iter()
            .enumerate()
            .map(|(i, p)| {
                let xyz: Option<Vec<f64>> =
                    p.as_array().map(|a| a.iter().filter_map(Value::as_f64).collect());
                match xyz.as_deref() {
                    Some(&[x, y, z]) if x.is_finite() && y.is_finite() && z.is_finite() => {
                        Ok(DVec3::new(x, y, z))
                    }
                    _ => Err(bad(key, format!("point {i} is {p}, not three finite numbers"))),
                }
            })
            .collect()
    };
    let rest = points_of("rest_points_world", "the rest lattice nodes in world coordinates")?;
    let deformed =
        points_of("deformed_points_world", "the deformed lattice nodes in world coordinates")?;

    // The rest lattice must be a regular grid: origin + u·e_u + v·e_v + w·e_w.
    let index = |u: usize, v: usize, w: usize| u + points[0] * (v + points[1] * w);
    let origin = rest[0];
    let edges = DMat3::from_cols(
        rest[index(1, 0, 0)] - origin,
        rest[index(0, 1, 0)] - origin,
        rest[index(0, 0, 1)] - origin,
    );
    let extent = edges.x_axis.length().max(edges.y_axis.length()).max(edges.z_axis.length());
    let det = edges.determinant();
    if !(extent > 0.0 && det.abs() > 1e-9 * extent.powi(3)) {
        return Err(bad(
            "rest_points_world",
            "is degenerate: its first nodes along u, v and w do not span a volume".into(),
        ));
    }
    let tolerance = 1e-5 * extent;
    for w in 0..points[2] {
        for v in 0..points[1] {
            for u in 0..points[0] {
                let want = origin + edges * DVec3::new(u as f64, v as f64, w as f64);
                let got = rest[index(u, v, w)];
                if (got - want).length() > tolerance {
                    return Err(bad(
                        "rest_points_world",
                        format!(
                            "is not a regular grid: node ({u}, {v}, {w}) is at {got:?}, {:.3e} \
                             from where the grid puts it",
                            (got - want).length()
                        ),
                    ));
                }
            }
        }
    }
    let displacements = deformed.iter().zip(&rest).map(|(p1, p0)| *p1 - *p0).collect();
    Ok(Lattice {
        op,
        points,
        interpolation,
        strength,
        origin,
        to_lattice: edges.inverse(),
        displacements,
    })
}

impl Lattice {
    /// A lattice of the given rest grid and node displacements (index u + nu·(v + nv·w)); for tests
    /// and tools that build one without a file.
    ///
    /// # Panics
    /// When `displacements` does not hold one entry per node or `edges` is singular.
    pub fn from_grid(
        points: [usize; 3],
        interpolation: [Interpolation; 3],
        origin: DVec3,
        edges: DMat3,
        displacements: Vec<DVec3>,
    ) -> Self {
        assert_eq!(displacements.len(), points[0] * points[1] * points[2], "one per node");
        assert!(edges.determinant() != 0.0, "singular lattice edges");
        Self {
            op: "lattice".into(),
            points,
            interpolation,
            strength: 1.0,
            origin,
            to_lattice: edges.inverse(),
            displacements,
        }
    }

    /// The same lattice with every node displacement scaled by `s`: the lattice a fraction `s` of
    /// the way from rest (0) to this deformation (1).
    pub fn scaled(&self, s: f64) -> Self {
        Self { strength: self.strength * s, ..self.clone() }
    }

    /// x' and the displacement gradient ∂(x' − x)/∂x at `x`, in f64.
    pub fn displacement_and_gradient(&self, x: DVec3) -> (DVec3, DMat3) {
        let uvw = self.to_lattice * (x - self.origin);
        let mut index = [[0usize; 4]; 3];
        let mut weight = [[0.0f64; 4]; 3];
        let mut slope = [[0.0f64; 4]; 3];
        for axis in 0..3 {
            let c = uvw[axis];
            let i = c.floor();
            let (w, dw) = self.interpolation[axis].weights(c - i);
            let n = self.points[axis] as i64;
            // Far outside the lattice every node index clamps to the same boundary node.
            let i = i.clamp(-4.0, n as f64 + 4.0) as i64;
            for (k, slot) in index[axis].iter_mut().enumerate() {
                *slot = (i - 1 + k as i64).clamp(0, n - 1) as usize;
            }
            weight[axis] = w;
            slope[axis] = dw;
        }
        let (nu, nv) = (self.points[0], self.points[1]);
        let mut d = DVec3::ZERO;
        // Σₖ Δₖ ⊗ ∇_(u,v,w) wₖ, columns ∂/∂u, ∂/∂v, ∂/∂w.
        let mut g = DMat3::ZERO;
        for c in 0..4 {
            let (ww, dww) = (weight[2][c], slope[2][c]);
            if ww == 0.0 && dww == 0.0 {
                continue;
            }
            for b in 0..4 {
                let (wv, dwv) = (weight[1][b], slope[1][b]);
                if wv == 0.0 && dwv == 0.0 {
                    continue;
                }
                for a in 0..4 {
                    let (wu, dwu) = (weight[0][a], slope[0][a]);
                    if wu == 0.0 && dwu == 0.0 {
                        continue;
                    }
                    let node = index[0][a] + nu * (index[1][b] + nv * index[2][c]);
                    let delta = self.displacements[node];
                    d += (wu * wv * ww) * delta;
                    g.x_axis += (dwu * wv * ww) * delta;
                    g.y_axis += (wu * dwv * ww) * delta;
                    g.z_axis += (wu * wv * dww) * delta;
                }
            }
        }
        (x + self.strength * d, self.strength * g * self.to_lattice)
    }

    /// x' at `x`, in f64.
    pub fn map_f64(&self, x: DVec3) -> DVec3 {
        self.displacement_and_gradient(x).0
    }

    /// F = ∂x'/∂x at `x`, in f64.
    pub fn gradient_f64(&self, x: DVec3) -> DMat3 {
        DMat3::IDENTITY + self.displacement_and_gradient(x).1
    }

    /// x' and F at `x`, in f32 (what the Gaussians use).
    pub fn map_and_gradient(&self, x: Vec3) -> (Vec3, Mat3) {
        let (y, g) = self.displacement_and_gradient(x.as_dvec3());
        (y.as_vec3(), (DMat3::IDENTITY + g).as_mat3())
    }

    /// x' at `x`, in f32.
    pub fn map(&self, x: Vec3) -> Vec3 {
        self.map_f64(x.as_dvec3()).as_vec3()
    }

    /// The world positions of the rest nodes, index u + nu·(v + nv·w).
    pub fn rest_nodes(&self) -> Vec<DVec3> {
        let edges = self.to_lattice.inverse();
        let mut out = Vec::with_capacity(self.displacements.len());
        for w in 0..self.points[2] {
            for v in 0..self.points[1] {
                for u in 0..self.points[0] {
                    out.push(self.origin + edges * DVec3::new(u as f64, v as f64, w as f64));
                }
            }
        }
        out
    }

    /// True when no node moves (the rest lattice of a dataset).
    pub fn is_identity(&self) -> bool {
        self.strength == 0.0 || self.displacements.iter().all(|d| *d == DVec3::ZERO)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::scene::procedural::SplitMix64;

    /// A 4×3×5 lattice with an irregular rotated grid and smoothly varying displacements.
    fn lattice(interpolation: Interpolation) -> Lattice {
        let points = [4, 3, 5];
        let edges = DMat3::from_cols(
            DVec3::new(0.3, 0.05, 0.0),
            DVec3::new(-0.04, 0.25, 0.02),
            DVec3::new(0.0, 0.03, 0.2),
        );
        let origin = DVec3::new(-0.5, -0.3, -0.4);
        let mut displacements = Vec::new();
        for w in 0..points[2] {
            for v in 0..points[1] {
                for u in 0..points[0] {
                    let (u, v, w) = (u as f64, v as f64, w as f64);
                    displacements.push(DVec3::new(
                        0.05 * (1.3 * w).sin() + 0.01 * u * v,
                        0.04 * (0.7 * u + w).cos(),
                        -0.03 * v * v + 0.02 * w,
                    ));
                }
            }
        }
        Lattice::from_grid(points, [interpolation; 3], origin, edges, displacements)
    }

    fn random_points(lat: &Lattice, count: usize, margin: f64, seed: u64) -> Vec<DVec3> {
        let mut rng = SplitMix64::new(seed);
        let edges = lat.to_lattice.inverse();
        let size = lat.points.map(|n| (n - 1) as f64);
        (0..count)
            .map(|_| {
                let uvw = DVec3::new(
                    -margin + (size[0] + 2.0 * margin) * rng.next_f32() as f64,
                    -margin + (size[1] + 2.0 * margin) * rng.next_f32() as f64,
                    -margin + (size[2] + 2.0 * margin) * rng.next_f32() as f64,
                );
                lat.origin + edges * uvw
            })
            .collect()
    }

    /// Central differences of the map, skipping points within `h` of a cell face (where F jumps).
    fn check_gradient_against_differences(lat: &Lattice) {
        let h = 1e-6;
        let mut checked = 0;
        for x in random_points(lat, 400, 0.5, 11) {
            let uvw = lat.to_lattice * (x - lat.origin);
            let near_face = (0..3).any(|a| {
                let f = uvw[a] - uvw[a].floor();
                !(1e-3..=1.0 - 1e-3).contains(&f)
            });
            if near_face {
                continue;
            }
            let f = lat.gradient_f64(x);
            for axis in 0..3 {
                let mut e = DVec3::ZERO;
                e[axis] = h;
                let column = (lat.map_f64(x + e) - lat.map_f64(x - e)) / (2.0 * h);
                let err = (column - f.col(axis)).abs().max_element();
                assert!(
                    err < 1e-7,
                    "{:?}: column {axis} {column:?} vs {:?}",
                    lat.interpolation,
                    f.col(axis)
                );
            }
            checked += 1;
        }
        assert!(checked > 300, "only {checked} points away from cell faces");
    }

    #[test]
    fn gradient_equals_central_differences() {
        for interpolation in [
            Interpolation::Linear,
            Interpolation::BSpline,
            Interpolation::Cardinal,
            Interpolation::CatmullRom,
        ] {
            check_gradient_against_differences(&lattice(interpolation));
        }
    }

    #[test]
    fn weights_sum_to_one_and_their_slopes_to_zero() {
        for interpolation in [
            Interpolation::Linear,
            Interpolation::BSpline,
            Interpolation::Cardinal,
            Interpolation::CatmullRom,
        ] {
            for k in 0..=10 {
                let t = k as f64 / 10.0;
                let (w, dw) = interpolation.weights(t);
                assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{interpolation:?} {t}");
                assert!(dw.iter().sum::<f64>().abs() < 1e-12, "{interpolation:?} {t}");
            }
        }
        // The B-spline's weights at a node are 1/6, 2/3, 1/6, 0.
        let (w, _) = Interpolation::BSpline.weights(0.0);
        assert_eq!(w, [1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0, 0.0]);
    }

    #[test]
    fn linear_lattice_interpolates_its_nodes_and_reproduces_affine_maps() {
        let lat = lattice(Interpolation::Linear);
        for (p0, d) in lat.rest_nodes().iter().zip(&lat.displacements) {
            let err = (lat.map_f64(*p0) - (*p0 + *d)).length();
            assert!(err < 1e-12, "node {p0:?}: {err}");
        }
        // Nodes moved by an affine map give that map everywhere inside, and its matrix as F.
        let m = DMat3::from_cols(
            DVec3::new(1.1, 0.2, 0.0),
            DVec3::new(-0.1, 0.9, 0.3),
            DVec3::new(0.05, 0.0, 1.2),
        );
        let t = DVec3::new(0.3, -0.2, 0.1);
        let affine: Vec<DVec3> = lat.rest_nodes().iter().map(|p| m * *p + t - *p).collect();
        let aff = Lattice { displacements: affine, ..lat.clone() };
        for x in random_points(&aff, 100, 0.0, 3) {
            assert!((aff.map_f64(x) - (m * x + t)).length() < 1e-12);
            let f = aff.gradient_f64(x);
            assert!((f - m).to_cols_array().iter().all(|v| v.abs() < 1e-12), "{f:?}");
        }
    }

    #[test]
    fn outside_the_lattice_points_follow_the_nearest_boundary_nodes() {
        let lat = lattice(Interpolation::Linear);
        let edges = lat.to_lattice.inverse();
        // Beyond node (0, 0, 0) along −u, −v and −w: clamped indices give that node's displacement.
        let x = lat.origin + edges * DVec3::new(-0.7, -0.5, -2.0);
        let want = x + lat.displacements[0];
        assert!((lat.map_f64(x) - want).length() < 1e-12);
        // With every index clamped the map is a translation: F = I.
        let f = lat.gradient_f64(x);
        assert!((f - DMat3::IDENTITY).to_cols_array().iter().all(|v| v.abs() < 1e-12), "{f:?}");
        // Beyond the lattice along u only, the map still varies along v and w, not along u.
        let x = lat.origin + edges * DVec3::new(-0.7, 0.5, 1.5);
        let d_du = lat.gradient_f64(x) * edges.col(0) - edges.col(0);
        assert!(d_du.abs().max_element() < 1e-12, "{d_du:?}");
        let d_dv = lat.gradient_f64(x) * edges.col(1) - edges.col(1);
        assert!(d_dv.abs().max_element() > 1e-3, "{d_dv:?}");
    }

    #[test]
    fn a_rest_lattice_is_the_identity_for_every_interpolation() {
        for interpolation in [Interpolation::Linear, Interpolation::BSpline] {
            let lat = lattice(interpolation).scaled(0.0);
            assert!(lat.is_identity());
            for x in random_points(&lat, 50, 1.0, 5) {
                assert_eq!(lat.map_f64(x), x);
            }
        }
    }

    fn file(points: &str, rest: &str, deformed: &str, interp: &str) -> String {
        format!(
            r#"{{"op": "bend", "points_uvw": {points}, "interpolation_uvw": {interp},
                "rest_points_world": {rest}, "deformed_points_world": {deformed}}}"#
        )
    }

    fn cube(offset: f64) -> String {
        let mut pts = Vec::new();
        for w in 0..2 {
            for v in 0..2 {
                for u in 0..2 {
                    pts.push(format!("[{}, {}, {}]", u as f64 + offset, v, w));
                }
            }
        }
        format!("[{}]", pts.join(", "))
    }

    #[test]
    fn parse_reads_a_file_and_names_the_key_of_each_mistake() {
        let path = Path::new("/data/obj/lattice_bend.json");
        let linear = r#"["KEY_LINEAR", "KEY_LINEAR", "KEY_LINEAR"]"#;
        let lat = parse(path, &file("[2, 2, 2]", &cube(0.0), &cube(0.5), linear)).unwrap();
        assert_eq!(lat.op, "bend");
        assert_eq!(lat.points, [2, 2, 2]);
        let x = DVec3::new(0.25, 0.5, 0.75);
        assert!((lat.map_f64(x) - (x + DVec3::new(0.5, 0.0, 0.0))).length() < 1e-12);

        let err = |text: &str| parse(path, text).unwrap_err().to_string();
        let e = err("{");
        assert!(e.contains("lattice_bend.json") && e.contains("not valid JSON"), "{e}");
        let e = err(r#"{"points_uvw": [2, 2, 2]}"#);
        assert!(
            e.contains("interpolation_uvw") && e.contains("/data/obj/lattice_bend.json"),
            "{e}"
        );
        let e = err(&file("[2, 2]", &cube(0.0), &cube(0.0), linear));
        assert!(e.contains("`points_uvw`"), "{e}");
        let e =
            err(&file("[2, 2, 2]", &cube(0.0), &cube(0.0), r#"["KEY_LINEAR", "X", "KEY_LINEAR"]"#));
        assert!(e.contains("`interpolation_uvw`") && e.contains("\"X\""), "{e}");
        let e = err(&file("[2, 2, 3]", &cube(0.0), &cube(0.0), linear));
        assert!(e.contains("`rest_points_world` holds 8 points") && e.contains("needs 12"), "{e}");
        let irregular = cube(0.0).replace("[1, 1, 1]", "[1.2, 1, 1]");
        let e = err(&file("[2, 2, 2]", &irregular, &cube(0.0), linear));
        assert!(
            e.contains("`rest_points_world` is not a regular grid") && e.contains("(1, 1, 1)"),
            "{e}"
        );
        let e = err(&file("[2, 2, 2]", &cube(0.0), "[[0, 0, \"a\"]]", linear));
        assert!(e.contains("`deformed_points_world`"), "{e}");
        // Without `op`, the file name gives the operator.
        let text =
            file("[2, 2, 2]", &cube(0.0), &cube(0.0), linear).replace(r#""op": "bend","#, "");
        assert_eq!(parse(Path::new("x/lattice_twist.json"), &text).unwrap().op, "twist");
        assert_eq!(op_of_file_name("lattice_rest.json"), Some("rest"));
        assert_eq!(op_of_file_name("lattice_.json"), None);
    }
}
