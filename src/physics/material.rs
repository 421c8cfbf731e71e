//! Constitutive models: Kirchhoff stress τ(F_E) and the plastic return mappings F_E ← Z(F_trial)
//! of `reference/mpm.md`. Pure functions of one particle's state.
//!
//! Conventions: F_E = U Σ Vᵀ is the rotation-variant SVD of [`svd3`] (U, V proper rotations, σ₃ < 0
//! for an inverted F). Hencky strain ε = ln Σ, ε̂ = ε − (tr ε / 3) 1, ‖·‖ the Frobenius norm, and
//! the Kirchhoff stress of a principal-space model is τ = U diag(τᵢ) Uᵀ.
//!
//! Inversion and collapse, model by model:
//! - fixed-corotated and snow use the signed σ₃, so an inverted F gets a restoring stress; snow's
//!   clamp band un-inverts F_E;
//! - neo-Hookean clamps J ≥ [`SIGMA_FLOOR`]³ inside ln J, a large restoring pressure;
//! - the Hencky-based models (metal, sand, foam, plasticine) clamp σ ≥ [`SIGMA_FLOOR`] before the
//!   logarithm, as the official code does, so an inverted axis reads as a 100× compression; their
//!   return mapping then returns the clamped, un-inverted F_E;
//! - the fluid clamps J to [[`FLUID_J_MIN`], [`FLUID_J_MAX`]].
//!
//! Cost: at most one SVD per call. [`project_and_stress`] shares it between the projection and the
//! stress; [`return_mapping`] followed by [`kirchhoff_stress`] takes two and gives the same result.

use glam::{DVec3, Mat3, Vec3};

use crate::math::svd::{Svd, svd3};

/// Lower clamp on singular values before a logarithm (the official code's 0.01).
pub const SIGMA_FLOOR: f32 = 0.01;
/// |log J_P| never exceeds this, so J_P and snow's hardening stay finite.
pub const LOG_JP_LIMIT: f32 = 20.0;
/// The fluid's volume ratio J is clamped to [FLUID_J_MIN, FLUID_J_MAX]: at J = 0.1 the pressure is
/// already K (10^γ − 1), far past any stable step, so the clamp only touches collapsed particles.
pub const FLUID_J_MIN: f32 = 0.1;
/// See [`FLUID_J_MIN`].
pub const FLUID_J_MAX: f32 = 10.0;
/// Principal stresses are clamped to ±this so τ stays finite for any finite F.
const STRESS_LIMIT: f64 = 1e30;
const SQRT_2_3: f32 = 0.816_496_6;

/// Lamé parameters from Young's modulus and Poisson's ratio.
pub fn lame(youngs_modulus: f32, poisson_ratio: f32) -> (f32, f32) {
    let (e, nu) = (youngs_modulus, poisson_ratio);
    let mu = e / (2.0 * (1.0 + nu));
    let lambda = e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu));
    (mu, lambda)
}

/// Which constitutive model a material follows, with the model's own parameters. Stresses are in
/// Pa, strains are Hencky (log) strains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Model {
    /// Fixed-corotated elasticity (PhysGaussian's `jelly`): τ = 2μ (F − R) Fᵀ + λ J (J − 1) I.
    FixedCorotated,
    /// Compressible neo-Hookean: τ = μ (F Fᵀ − I) + λ ln J I.
    NeoHookean,
    /// von Mises plasticity on Hencky strain (`metal`): ‖dev τ‖ ≤ τ_Y, with linear hardening
    /// τ_Y += 2μ ξ Δγ (`hardening` = ξ, 0 for none).
    VonMises { yield_stress: f32, hardening: f32 },
    /// Drucker–Prager sand (Klár et al. 2016) with the volume correction of Tampubolon et al. 2017.
    /// `cohesion` is a dimensionless Hencky strain per axis: the cone's tip moves to ε = c·1, so
    /// the sand holds a hydrostatic tension up to (3λ + 2μ) c. 0 is dry sand.
    DruckerPrager { friction_angle_deg: f32, cohesion: f32 },
    /// Herschel–Bulkley viscoplasticity (`foam`, `paste`; Yue et al. 2015): overstress
    /// ‖s‖ − √(2/3) τ_Y = η γ̇^h. `viscosity` η is in Pa·s^h; `flow_index` h > 0 (1 is Bingham,
    /// < 1 shear-thinning, > 1 shear-thickening).
    HerschelBulkley { yield_stress: f32, viscosity: f32, flow_index: f32 },
    /// Stomakhin et al. 2013 snow: singular values clamped to [1 − θ_c, 1 + θ_s], the rest moved
    /// into J_P, fixed-corotated stress with μ, λ scaled by exp(ξ (1 − J_P)).
    Snow { critical_compression: f32, critical_stretch: f32, hardening: f32 },
    /// von Mises with softening τ_Y −= softening · Δγ (`softening` in Pa per unit plastic strain);
    /// once τ_Y ≤ 0 the particle has failed and carries no stress. `yield_stress` must be > 0 (the
    /// spec validates it): a particle that starts at τ_Y ≤ 0 has failed from the first step.
    Plasticine { yield_stress: f32, softening: f32 },
    /// Weakly compressible fluid: τ = −p J I, p = K (J^(−γ) − 1); F is reset to J^(1/3) I each
    /// step. E and ν are unused.
    Fluid { bulk_modulus: f32, gamma: f32 },
}

impl Model {
    /// PhysGaussian's `plane_config.json` metal: yield stress 100 Pa at E = 1e5 (a yield strain
    /// τ_Y / 2μ ≈ 1.3e-3), hardening off as the official default.
    pub const METAL: Model = Model::VonMises { yield_stress: 100.0, hardening: 0.0 };
    /// The official default friction angle 25°, dry (cohesionless) as in Klár et al. 2016.
    pub const SAND: Model = Model::DruckerPrager { friction_angle_deg: 25.0, cohesion: 0.0 };
    /// Bingham (h = 1, the official foam model). Chosen values: at E = 1e5 and the official
    /// 1e-4 s substep, η / (2μ Δt) ≈ 1.3–1.4, so an overstress relaxes over a few substeps.
    pub const FOAM: Model =
        Model::HerschelBulkley { yield_stress: 100.0, viscosity: 10.0, flow_index: 1.0 };
    /// A stiffer, shear-thinning paste (chosen values; h = 0.5 thins like toothpaste does).
    pub const PASTE: Model =
        Model::HerschelBulkley { yield_stress: 200.0, viscosity: 20.0, flow_index: 0.5 };
    /// Stomakhin et al. 2013's parameters: θ_c = 2.5e-2, θ_s = 7.5e-3, ξ = 10.
    pub const SNOW: Model =
        Model::Snow { critical_compression: 2.5e-2, critical_stretch: 7.5e-3, hardening: 10.0 };
    /// Chosen values: the metal yield stress, and softening that makes a particle fail after an
    /// accumulated plastic strain of τ_Y / softening = 0.1. (The official default softening 0.1 Pa
    /// is negligible against any real yield stress.)
    pub const PLASTICINE: Model = Model::Plasticine { yield_stress: 100.0, softening: 1000.0 };
    /// Tait's γ = 7 (Becker & Teschner 2007); K = 1e5 Pa gives a sound speed √(Kγ/ρ) ≈ 26 m/s at
    /// ρ = 1000, within the CFL bound of the official 1e-4 s substep at dx = 1/100.
    pub const WATER: Model = Model::Fluid { bulk_modulus: 1e5, gamma: 7.0 };
}

/// The Drucker–Prager friction coefficient α = √(2/3) · 2 sin φ / (3 − sin φ) (Klár et al. 2016).
pub fn drucker_prager_alpha(friction_angle_deg: f32) -> f32 {
    let s = friction_angle_deg.to_radians().sin();
    SQRT_2_3 * 2.0 * s / (3.0 - s)
}

/// A material: a model with its elastic constants and density.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    pub model: Model,
    /// Shear modulus μ.
    pub mu: f32,
    /// First Lamé parameter λ.
    pub lambda: f32,
    /// Density ρ (kg/m³ in simulation units).
    pub density: f32,
}

impl Material {
    pub fn new(model: Model, youngs_modulus: f32, poisson_ratio: f32, density: f32) -> Self {
        let (mu, lambda) = lame(youngs_modulus, poisson_ratio);
        Self { model, mu, lambda, density }
    }

    /// Stomakhin et al. 2013's snow: E = 1.4e5 Pa, ν = 0.2, ρ = 400 kg/m³, the paper's parameters.
    pub fn stomakhin_snow() -> Self {
        Self::new(Model::SNOW, 1.4e5, 0.2, 400.0)
    }

    /// The wave speed at rest for the CFL bound: √((λ + 2μ)/ρ), or the fluid's sound speed
    /// √(Kγ/ρ). Snow stiffens by up to exp(ξ) under compression, which this does not include.
    pub fn wave_speed(&self) -> f32 {
        match self.model {
            Model::Fluid { bulk_modulus, gamma } => (bulk_modulus * gamma / self.density).sqrt(),
            _ => ((self.lambda + 2.0 * self.mu) / self.density).sqrt(),
        }
    }
}

/// Per-particle plastic state. `yield_stress` is the current τ_Y (metal, foam, plasticine; ≤ 0
/// marks a failed plasticine particle); `log_jp` is ln J_P, the log of the plastic volume change
/// (sand's stored dilation, snow's J_P).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlasticState {
    pub yield_stress: f32,
    pub log_jp: f32,
}

impl PlasticState {
    /// The state at t = 0: the model's initial yield stress, J_P = 1.
    pub fn initial(material: &Material) -> Self {
        let yield_stress = match material.model {
            Model::VonMises { yield_stress, .. }
            | Model::HerschelBulkley { yield_stress, .. }
            | Model::Plasticine { yield_stress, .. } => yield_stress,
            _ => 0.0,
        };
        Self { yield_stress, log_jp: 0.0 }
    }

    /// Whether this is a failed (stress-free) plasticine particle.
    pub fn has_failed(&self, material: &Material) -> bool {
        matches!(material.model, Model::Plasticine { .. }) && self.yield_stress <= 0.0
    }
}

/// The plastic projection F_E ← Z(F_trial); elastic models return F_trial unchanged.
pub fn return_mapping(
    material: &Material,
    f_trial: Mat3,
    state: &mut PlasticState,
    dt: f32,
) -> Mat3 {
    match material.model {
        Model::FixedCorotated | Model::NeoHookean => f_trial,
        Model::Fluid { .. } => fluid_reset(fluid_volume(&f_trial)),
        _ if state.has_failed(material) => debris(&f_trial),
        _ => {
            let svd = svd3(&f_trial);
            match project(material, &svd, state, dt) {
                Some(sigma) => compose(&svd, sigma),
                None => f_trial,
            }
        }
    }
}

/// Kirchhoff stress τ = P Fᵀ of the elastic deformation gradient `f`.
pub fn kirchhoff_stress(material: &Material, f: &Mat3, state: &PlasticState) -> Mat3 {
    match material.model {
        Model::NeoHookean => neo_hookean_stress(material.mu, material.lambda, f),
        Model::Fluid { bulk_modulus, gamma } => fluid_stress(bulk_modulus, gamma, fluid_volume(f)),
        _ if state.has_failed(material) => Mat3::ZERO,
        _ => {
            let svd = svd3(f);
            rotate_diagonal(&svd.u, principal_stress(material, state, svd.sigma))
        }
    }
}

/// [`return_mapping`] then [`kirchhoff_stress`] on one SVD: returns (F_E, τ). Models without a
/// principal-space projection (neo-Hookean, fluid) take no SVD at all.
pub fn project_and_stress(
    material: &Material,
    f_trial: Mat3,
    state: &mut PlasticState,
    dt: f32,
) -> (Mat3, Mat3) {
    match material.model {
        Model::NeoHookean => (f_trial, neo_hookean_stress(material.mu, material.lambda, &f_trial)),
        Model::Fluid { bulk_modulus, gamma } => {
            let j = fluid_volume(&f_trial);
            let f_e = fluid_reset(j);
            (f_e, fluid_stress(bulk_modulus, gamma, fluid_volume(&f_e)))
        }
        _ if state.has_failed(material) => (debris(&f_trial), Mat3::ZERO),
        _ => {
            let svd = svd3(&f_trial);
            let projected = project(material, &svd, state, dt);
            let f_e = projected.map_or(f_trial, |sigma| compose(&svd, sigma));
            let sigma = projected.unwrap_or(svd.sigma);
            // A plasticine particle that fails in this projection is already stress-free.
            let tau = if state.has_failed(material) {
                Mat3::ZERO
            } else {
                rotate_diagonal(&svd.u, principal_stress(material, state, sigma))
            };
            (f_e, tau)
        }
    }
}

/// A failed particle is stress-free debris: it keeps the rotation of F_trial and sheds the strain,
/// so its Gaussian turns with the flow but is not stretched into a needle by unbounded F.
fn debris(f_trial: &Mat3) -> Mat3 {
    let svd = svd3(f_trial);
    svd.u * svd.v.transpose()
}

/// The model's projection in principal space: the new elastic singular values (None: F_E =
/// F_trial), updating the plastic state.
fn project(material: &Material, svd: &Svd, state: &mut PlasticState, dt: f32) -> Option<Vec3> {
    let (mu, lambda) = (material.mu, material.lambda);
    match material.model {
        Model::FixedCorotated | Model::NeoHookean | Model::Fluid { .. } => None,
        Model::VonMises { hardening, .. } => {
            let (sigma, dgamma) = von_mises(svd.sigma, mu, state.yield_stress);
            state.yield_stress += 2.0 * mu * hardening * dgamma;
            sigma
        }
        Model::Plasticine { softening, .. } => {
            if state.yield_stress <= 0.0 {
                return None;
            }
            let (sigma, dgamma) = von_mises(svd.sigma, mu, state.yield_stress);
            state.yield_stress -= softening * dgamma;
            sigma
        }
        Model::DruckerPrager { friction_angle_deg, cohesion } => {
            let alpha = drucker_prager_alpha(friction_angle_deg);
            let (sigma, log_jp) =
                drucker_prager(svd.sigma, mu, lambda, alpha, cohesion, state.log_jp);
            state.log_jp = log_jp;
            sigma
        }
        Model::HerschelBulkley { viscosity, flow_index, .. } => {
            herschel_bulkley(svd.sigma, mu, state.yield_stress, viscosity, flow_index, dt)
        }
        Model::Snow { critical_compression, critical_stretch, .. } => {
            let (sigma, log_jp) =
                snow(svd.sigma, critical_compression, critical_stretch, state.log_jp);
            state.log_jp = log_jp;
            sigma
        }
    }
}

/// Principal Kirchhoff stresses τᵢ (τ = U diag(τᵢ) Uᵀ) for elastic singular values `sigma`.
fn principal_stress(material: &Material, state: &PlasticState, sigma: Vec3) -> Vec3 {
    let (mu, lambda) = (material.mu, material.lambda);
    match material.model {
        Model::FixedCorotated => fixed_corotated_principal(mu as f64, lambda as f64, sigma),
        Model::Snow { hardening, .. } => {
            let h = snow_hardening(hardening, state.log_jp);
            fixed_corotated_principal(mu as f64 * h, lambda as f64 * h, sigma)
        }
        // The callers give a failed plasticine particle zero stress before reaching here.
        Model::VonMises { .. }
        | Model::DruckerPrager { .. }
        | Model::HerschelBulkley { .. }
        | Model::Plasticine { .. } => hencky_principal(mu, lambda, sigma),
        Model::NeoHookean => {
            // τ = μ (F Fᵀ − I) + λ ln J I has principal values μ (σ² − 1) + λ ln J.
            let j = (sigma.x * sigma.y * sigma.z).max(SIGMA_FLOOR.powi(3));
            mu * (sigma * sigma - Vec3::ONE) + Vec3::splat(lambda * j.ln())
        }
        Model::Fluid { bulk_modulus, gamma } => {
            let j = (sigma.x * sigma.y * sigma.z).clamp(FLUID_J_MIN, FLUID_J_MAX);
            Vec3::splat(fluid_pressure_term(bulk_modulus, gamma, j))
        }
    }
}

/// Hencky strain ln max(σ, SIGMA_FLOOR) and whether any σ was clamped.
#[inline]
fn log_strain(sigma: Vec3) -> (Vec3, bool) {
    let clamped = sigma.max(Vec3::splat(SIGMA_FLOOR));
    (Vec3::new(clamped.x.ln(), clamped.y.ln(), clamped.z.ln()), clamped != sigma)
}

#[inline]
fn exp3(v: Vec3) -> Vec3 {
    Vec3::new(v.x.exp(), v.y.exp(), v.z.exp())
}

/// The exact Hencky (StVK on log strain) stress: τᵢ = 2μ εᵢ + λ Σ ε (not the official code's
/// version, which multiplies each by σᵢ).
#[inline]
fn hencky_principal(mu: f32, lambda: f32, sigma: Vec3) -> Vec3 {
    let (eps, _) = log_strain(sigma);
    let tr = eps.x + eps.y + eps.z;
    let tau = 2.0 * mu * eps + Vec3::splat(lambda * tr);
    clamp_stress(tau.as_dvec3())
}

/// Fixed-corotated principal stress: (F − R) Fᵀ = U (Σ − I) Σ Uᵀ, so τᵢ = 2μ (σᵢ − 1) σᵢ + λ J (J − 1).
/// In f64 because J = σ₁σ₂σ₃ overflows f32 long before the SVD does.
#[inline]
fn fixed_corotated_principal(mu: f64, lambda: f64, sigma: Vec3) -> Vec3 {
    let s = sigma.as_dvec3();
    let j = s.x * s.y * s.z;
    let tau = 2.0 * mu * (s - DVec3::ONE) * s + DVec3::splat(lambda * j * (j - 1.0));
    clamp_stress(tau)
}

#[inline]
fn clamp_stress(tau: DVec3) -> Vec3 {
    tau.clamp(DVec3::splat(-STRESS_LIMIT), DVec3::splat(STRESS_LIMIT)).as_vec3()
}

fn neo_hookean_stress(mu: f32, lambda: f32, f: &Mat3) -> Mat3 {
    let j = f.determinant().max(SIGMA_FLOOR.powi(3));
    let b = *f * f.transpose();
    mu * (b - Mat3::IDENTITY) + Mat3::from_diagonal(Vec3::splat(lambda * j.ln()))
}

/// Radial return of von Mises plasticity on the deviatoric Hencky strain: if ‖s‖ = 2μ‖ε̂‖ > τ_Y,
/// Δγ = ‖ε̂‖ − τ_Y / 2μ and ε ← ε − Δγ ε̂ / ‖ε̂‖, which keeps tr ε (the volume) and leaves
/// ‖s‖ = τ_Y. Returns the new σ (None: unchanged) and Δγ.
fn von_mises(sigma: Vec3, mu: f32, yield_stress: f32) -> (Option<Vec3>, f32) {
    let (eps, clamped) = log_strain(sigma);
    let tr = eps.x + eps.y + eps.z;
    let dev = eps - Vec3::splat(tr / 3.0);
    let norm = dev.length();
    // A negative τ_Y (softened past zero) removes all shear, never more.
    let tau_y = yield_stress.max(0.0);
    if norm > 0.0 && 2.0 * mu * norm > tau_y {
        let dgamma = norm - tau_y / (2.0 * mu);
        (Some(exp3(eps - (dgamma / norm) * dev)), dgamma)
    } else {
        (clamped.then(|| sigma.max(Vec3::splat(SIGMA_FLOOR))), 0.0)
    }
}

/// Drucker–Prager return mapping (Klár et al. 2016) with volume correction. The
/// dilation stored in ln J_P by earlier tip projections is added back to the trial strain
/// (Tampubolon et al. 2017's volume correction), so a compressed particle first uses up the volume it
/// gained while separated instead of meeting an elastic resistance. Then:
/// - tr ε > 0 (past the tip at ε = c·1): F_E = e^c U Vᵀ and ln J_P keeps the excess volume;
/// - else Δγ = ‖ε̂‖ + ((3λ + 2μ)/2μ) tr ε α; if Δγ > 0, ε ← ε − Δγ ε̂/‖ε̂‖ onto the cone;
///   ln J_P returns to 0 because F_E now holds all of the volume change.
///
/// Either way ln J_P gains ln det F_trial − ln det F_E. Returns the new σ and ln J_P.
fn drucker_prager(
    sigma: Vec3,
    mu: f32,
    lambda: f32,
    alpha: f32,
    cohesion: f32,
    log_jp: f32,
) -> (Option<Vec3>, f32) {
    let (eps_trial, clamped) = log_strain(sigma);
    let eps = eps_trial + Vec3::splat(log_jp / 3.0);
    let shifted = eps - Vec3::splat(cohesion);
    let tr = shifted.x + shifted.y + shifted.z;
    if tr > 0.0 {
        return (Some(Vec3::splat(cohesion.exp())), tr.min(LOG_JP_LIMIT));
    }
    let dev = eps - Vec3::splat((eps.x + eps.y + eps.z) / 3.0);
    let norm = dev.length();
    let dgamma = norm + (3.0 * lambda + 2.0 * mu) / (2.0 * mu) * tr * alpha;
    if dgamma > 0.0 && norm > 0.0 {
        // With α ≥ 0 and tr ε ≤ 0, Δγ ≤ ‖ε̂‖; the cap guards a negative friction angle.
        (Some(exp3(eps - (dgamma / norm).min(1.0) * dev)), 0.0)
    } else if log_jp != 0.0 || clamped {
        (Some(exp3(eps)), 0.0)
    } else {
        (None, 0.0)
    }
}

/// Herschel–Bulkley viscoplastic return mapping (Yue et al. 2015): trial s = 2μ ε̂,
/// overstress y = ‖s‖ − √(2/3) τ_Y; if y > 0 the new ‖s‖ = √(2/3) τ_Y + x with x from
/// [`herschel_bulkley_overstress`], then ε = (‖s‖_new / ‖s‖) ε̂ + (tr ε / 3) 1.
fn herschel_bulkley(
    sigma: Vec3,
    mu: f32,
    yield_stress: f32,
    viscosity: f32,
    flow_index: f32,
    dt: f32,
) -> Option<Vec3> {
    let (eps, clamped) = log_strain(sigma);
    let tr = eps.x + eps.y + eps.z;
    let dev = eps - Vec3::splat(tr / 3.0);
    let norm = dev.length();
    let s_norm = 2.0 * mu * norm;
    let y = s_norm - SQRT_2_3 * yield_stress.max(0.0);
    if y > 0.0 && norm > 0.0 {
        // μ̂ = μ tr(b̄_E)/3 with b̄_E = J^(−2/3) F_E F_Eᵀ, the volume-preserving left Cauchy–Green
        // tensor of Yue et al.: its eigenvalues are J^(−2/3) σᵢ² = exp(2 ε̂ᵢ). (The official code
        // drops the J^(−2/3), which makes the viscosity depend on compression.)
        let b_bar = exp3(2.0 * dev);
        let mu_hat = mu * (b_bar.x + b_bar.y + b_bar.z) / 3.0;
        let x = herschel_bulkley_overstress(y, viscosity, flow_index, 2.0 * mu_hat * dt);
        let s_new = s_norm - y + x;
        Some(exp3((s_new / s_norm) * dev + Vec3::splat(tr / 3.0)))
    } else {
        clamped.then(|| sigma.max(Vec3::splat(SIGMA_FLOOR)))
    }
}

/// The overstress x = ‖s_new‖ − √(2/3) τ_Y ∈ [0, y] left after one backward-Euler step of
/// Herschel–Bulkley flow. The plastic rate is γ̇ = (x/η)^(1/h) and the step removes 2μ̂ Δt γ̇ from
/// ‖s‖, so x solves
///
///   x + 2μ̂ Δt (x/η)^(1/h) = y.
///
/// For h = 1 (Bingham) that is x = y / (1 + 2μ̂Δt/η), i.e. Yue et al.'s
/// ‖s‖ ← ‖s‖ − y / (1 + η / (2μ̂Δt)). `c` is 2μ̂Δt. η = 0 is perfectly plastic (x = 0).
fn herschel_bulkley_overstress(y: f32, eta: f32, h: f32, c: f32) -> f32 {
    // NaN parameters fall into one of the limits below rather than giving NaN.
    if y.is_nan() || y <= 0.0 || eta.is_nan() || eta <= 0.0 {
        return 0.0;
    }
    if eta == f32::INFINITY || c.is_nan() || c <= 0.0 {
        return y;
    }
    if h == 1.0 || h.is_nan() || h <= 0.0 || h == f32::INFINITY {
        return y / (1.0 + c / eta);
    }
    // With x = y z the equation is z + k z^p = 1, p = 1/h, k = (c/η)(y/η)^(p − 1), formed in logs
    // so that no power overflows.
    let (y, eta, p) = (y as f64, eta as f64, 1.0 / h as f64);
    let ln_k = (c as f64 / eta).ln() + (p - 1.0) * (y / eta).ln();
    (y * herschel_bulkley_log_root(ln_k, p).exp()) as f32
}

/// ln z for the root z ∈ (0, 1] of z + k z^p = 1 (k = e^ln_k > 0, p > 0), by Newton's method on
/// u = ln z (z itself underflows for k ≫ 1 and p ≪ 1).
/// φ(u) = e^u + e^(ln k + p u) − 1 is increasing and convex, so Newton started where φ ≥ 0 (at
/// u₀ = min(0, −ln k / p)) decreases monotonically to the root without overshooting.
fn herschel_bulkley_log_root(ln_k: f64, p: f64) -> f64 {
    if ln_k.is_nan() {
        return 0.0;
    }
    let ln2 = std::f64::consts::LN_2;
    // The root has e^u < 1 and k e^(pu) < 1, and one of the two terms is at least 1/2.
    let hi = (-ln_k / p).min(0.0);
    let lo = (-ln2).min((-ln2 - ln_k) / p);
    let mut u = hi;
    for _ in 0..100 {
        let a = u.exp();
        let b = (ln_k + p * u).exp();
        let phi = a + b - 1.0;
        if phi <= 0.0 {
            break;
        }
        let step = phi / (a + p * b);
        u = (u - step).max(lo);
        if step <= 1e-15 * (1.0 + u.abs()) {
            break;
        }
    }
    u
}

/// Stomakhin et al. 2013: clamp σ to [1 − θ_c, 1 + θ_s] and move the rest into J_P
/// (J_P ← J_P det Σ_trial / det Σ_E). An inverted axis counts as σ = SIGMA_FLOOR, the most
/// compression J_P records in one step. Returns the new σ (None: inside the band) and ln J_P.
fn snow(sigma: Vec3, theta_c: f32, theta_s: f32, log_jp: f32) -> (Option<Vec3>, f32) {
    let clamped = sigma.clamp(Vec3::splat(1.0 - theta_c), Vec3::splat(1.0 + theta_s));
    if clamped == sigma {
        return (None, log_jp);
    }
    let (eps_trial, _) = log_strain(sigma);
    let moved = (eps_trial.x + eps_trial.y + eps_trial.z)
        - (clamped.x.ln() + clamped.y.ln() + clamped.z.ln());
    (Some(clamped), (log_jp + moved).clamp(-LOG_JP_LIMIT, LOG_JP_LIMIT))
}

/// exp(ξ (1 − J_P)); the exponent is capped so μ, λ stay finite for extreme ξ.
fn snow_hardening(xi: f32, log_jp: f32) -> f64 {
    let jp = (log_jp.clamp(-LOG_JP_LIMIT, LOG_JP_LIMIT) as f64).exp();
    (xi as f64 * (1.0 - jp)).min(600.0).exp()
}

/// The fluid's J = det F, clamped (an inverted particle reads as the most compressed one).
#[inline]
fn fluid_volume(f: &Mat3) -> f32 {
    f.determinant().clamp(FLUID_J_MIN, FLUID_J_MAX)
}

/// F_E = J^(1/3) I: a fluid keeps only its volume, so shear never builds up.
#[inline]
fn fluid_reset(j: f32) -> Mat3 {
    Mat3::from_diagonal(Vec3::splat(j.cbrt()))
}

/// −p J with p = K (J^(−γ) − 1): positive pressure (compressive τ) when J < 1.
#[inline]
fn fluid_pressure_term(bulk_modulus: f32, gamma: f32, j: f32) -> f32 {
    let p = bulk_modulus as f64 * ((j as f64).powf(-(gamma as f64)) - 1.0);
    (-p * j as f64).clamp(-STRESS_LIMIT, STRESS_LIMIT) as f32
}

#[inline]
fn fluid_stress(bulk_modulus: f32, gamma: f32, j: f32) -> Mat3 {
    Mat3::from_diagonal(Vec3::splat(fluid_pressure_term(bulk_modulus, gamma, j)))
}

/// U diag(σ) Vᵀ.
#[inline]
fn compose(svd: &Svd, sigma: Vec3) -> Mat3 {
    let u = &svd.u;
    Mat3::from_cols(u.x_axis * sigma.x, u.y_axis * sigma.y, u.z_axis * sigma.z) * svd.v.transpose()
}

/// U diag(d) Uᵀ, computed entry by entry in the same order for (i, j) and (j, i) so that the
/// result is exactly symmetric.
#[inline]
fn rotate_diagonal(u: &Mat3, d: Vec3) -> Mat3 {
    let r = [u.row(0), u.row(1), u.row(2)];
    let e = |i: usize, j: usize| {
        let (a, b) = if i <= j { (r[i], r[j]) } else { (r[j], r[i]) };
        a.x * b.x * d.x + a.y * b.y * d.y + a.z * b.z * d.z
    };
    Mat3::from_cols(
        Vec3::new(e(0, 0), e(1, 0), e(2, 0)),
        Vec3::new(e(0, 1), e(1, 1), e(2, 1)),
        Vec3::new(e(0, 2), e(1, 2), e(2, 2)),
    )
}

#[cfg(test)]
mod tests {
    use glam::DMat3;

    use super::*;
    use crate::math::svd::svd3_f64;

    const E: f32 = 1e5;
    const NU: f32 = 0.3;
    const DT: f32 = 1e-4;

    struct Rng(u64);

    impl Rng {
        /// Uniform in [−1, 1).
        fn next(&mut self) -> f32 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        }

        fn vec3(&mut self) -> Vec3 {
            Vec3::new(self.next(), self.next(), self.next())
        }

        fn mat(&mut self, scale: f32) -> Mat3 {
            Mat3::from_cols_array(&std::array::from_fn(|_| scale * self.next()))
        }

        fn rotation(&mut self) -> Mat3 {
            let q = glam::Quat::from_xyzw(self.next(), self.next(), self.next(), self.next());
            Mat3::from_quat(if q.length() > 1e-3 { q.normalize() } else { glam::Quat::IDENTITY })
        }

        /// Q₁ diag(stretch) Q₂ with random rotations.
        fn with_singular_values(&mut self, s: Vec3) -> Mat3 {
            self.rotation() * Mat3::from_diagonal(s) * self.rotation()
        }
    }

    fn max_abs(m: &Mat3) -> f32 {
        m.to_cols_array().iter().fold(0.0f32, |a, x| a.max(x.abs()))
    }

    fn deviator(m: &Mat3) -> Mat3 {
        let tr = m.x_axis.x + m.y_axis.y + m.z_axis.z;
        *m - Mat3::from_diagonal(Vec3::splat(tr / 3.0))
    }

    fn frobenius(m: &Mat3) -> f32 {
        m.to_cols_array().iter().map(|x| x * x).sum::<f32>().sqrt()
    }

    fn trace(m: &Mat3) -> f32 {
        m.x_axis.x + m.y_axis.y + m.z_axis.z
    }

    fn all_models() -> Vec<Model> {
        vec![
            Model::FixedCorotated,
            Model::NeoHookean,
            Model::VonMises { yield_stress: 1e3, hardening: 0.5 },
            Model::METAL,
            Model::SAND,
            Model::DruckerPrager { friction_angle_deg: 35.0, cohesion: 0.01 },
            Model::FOAM,
            Model::PASTE,
            Model::HerschelBulkley { yield_stress: 50.0, viscosity: 5.0, flow_index: 2.0 },
            Model::SNOW,
            Model::PLASTICINE,
            Model::WATER,
        ]
    }

    /// Sorted f64 singular values of `f`.
    fn singular_values(f: &Mat3) -> DVec3 {
        svd3_f64(&f.as_dmat3()).1
    }

    // Energy densities Ψ(F) in f64, written independently of the code under test.

    fn fcr_energy(mu: f64, lambda: f64, f: &DMat3) -> f64 {
        let (u, _, v) = svd3_f64(f);
        let d = *f - u * v.transpose();
        let j = f.determinant();
        mu * d.to_cols_array().iter().map(|x| x * x).sum::<f64>() + 0.5 * lambda * (j - 1.0).powi(2)
    }

    fn nh_energy(mu: f64, lambda: f64, f: &DMat3) -> f64 {
        let c = f.transpose() * *f;
        let ln_j = f.determinant().ln();
        0.5 * mu * (c.x_axis.x + c.y_axis.y + c.z_axis.z - 3.0) - mu * ln_j
            + 0.5 * lambda * ln_j * ln_j
    }

    fn hencky_energy(mu: f64, lambda: f64, f: &DMat3) -> f64 {
        let s = svd3_f64(f).1;
        let e = DVec3::new(s.x.ln(), s.y.ln(), s.z.ln());
        mu * e.length_squared() + 0.5 * lambda * (e.x + e.y + e.z).powi(2)
    }

    /// τ = (∂Ψ/∂F) Fᵀ by central differences.
    fn fd_kirchhoff(psi: impl Fn(&DMat3) -> f64, f: &Mat3) -> Mat3 {
        let f = f.as_dmat3();
        let h = 1e-6;
        let mut p = DMat3::ZERO;
        for c in 0..3 {
            for r in 0..3 {
                let mut plus = f;
                let mut minus = f;
                plus.col_mut(c)[r] += h;
                minus.col_mut(c)[r] -= h;
                p.col_mut(c)[r] = (psi(&plus) - psi(&minus)) / (2.0 * h);
            }
        }
        (p * f.transpose()).as_mat3()
    }

    fn check_against_energy(model: Model, psi: impl Fn(f64, f64, &DMat3) -> f64) {
        let mat = Material::new(model, E, NU, 1000.0);
        let (mu, lambda) = (mat.mu as f64, mat.lambda as f64);
        let state = PlasticState::initial(&mat);
        let mut rng = Rng(0x2545f4914f6cdd1d);
        for k in 0..60 {
            // Near identity, then moderate stretch (singular values in [0.6, 1.6]).
            let f = if k < 30 {
                Mat3::IDENTITY + rng.mat(0.1)
            } else {
                let s = Vec3::new(
                    1.1 + 0.5 * rng.next(),
                    1.0 + 0.3 * rng.next(),
                    0.9 + 0.3 * rng.next(),
                );
                rng.with_singular_values(s)
            };
            let want = fd_kirchhoff(|g| psi(mu, lambda, g), &f);
            let got = kirchhoff_stress(&mat, &f, &state);
            let tol = 1e-4 * max_abs(&want).max(0.01 * mat.mu);
            assert!(
                max_abs(&(got - want)) <= tol,
                "{model:?} F = {f:?}\n got {got:?}\nwant {want:?}"
            );
        }
    }

    #[test]
    fn fixed_corotated_stress_is_the_energy_derivative() {
        check_against_energy(Model::FixedCorotated, fcr_energy);
    }

    #[test]
    fn neo_hookean_stress_is_the_energy_derivative() {
        check_against_energy(Model::NeoHookean, nh_energy);
    }

    #[test]
    fn hencky_stress_is_the_energy_derivative() {
        // The stress every Hencky-based model uses while elastic (metal at a huge yield stress).
        check_against_energy(Model::VonMises { yield_stress: 1e30, hardening: 0.0 }, hencky_energy);
    }

    #[test]
    fn every_model_is_stress_free_at_rest() {
        for model in all_models() {
            let mat = Material::new(model, E, NU, 1000.0);
            let mut state = PlasticState::initial(&mat);
            let (f_e, tau) = project_and_stress(&mat, Mat3::IDENTITY, &mut state, DT);
            assert!(max_abs(&(f_e - Mat3::IDENTITY)) < 1e-6, "{model:?}: {f_e:?}");
            assert!(max_abs(&tau) < 1e-3, "{model:?}: {tau:?}");
            assert!(max_abs(&kirchhoff_stress(&mat, &Mat3::IDENTITY, &state)) < 1e-3);
        }
    }

    #[test]
    fn stresses_are_symmetric_and_rotation_invariant() {
        let mut rng = Rng(0x9e3779b97f4a7c15);
        for model in all_models() {
            let mat = Material::new(model, E, NU, 1000.0);
            let state = PlasticState::initial(&mat);
            for _ in 0..40 {
                let f = Mat3::IDENTITY + rng.mat(0.2);
                let q = rng.rotation();
                let tau = kirchhoff_stress(&mat, &f, &state);
                assert_eq!(tau, tau.transpose(), "{model:?}");
                let rotated = kirchhoff_stress(&mat, &(q * f), &state);
                let want = q * tau * q.transpose();
                let tol = 1e-4 * max_abs(&tau).max(1.0);
                assert!(max_abs(&(rotated - want)) <= tol, "{model:?}: {rotated:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn hencky_stress_of_a_diagonal_stretch_is_exact() {
        let mat = Material::new(Model::METAL, E, NU, 1000.0);
        let state = PlasticState { yield_stress: 1e30, log_jp: 0.0 };
        let s = Vec3::new(1.5, 0.7, 1.2);
        let tau = kirchhoff_stress(&mat, &Mat3::from_diagonal(s), &state);
        let e = Vec3::new(s.x.ln(), s.y.ln(), s.z.ln());
        let want = 2.0 * mat.mu * e + Vec3::splat(mat.lambda * (e.x + e.y + e.z));
        let want = Mat3::from_diagonal(want);
        assert!(max_abs(&(tau - want)) <= 1e-5 * max_abs(&want), "{tau:?} vs {want:?}");
    }

    #[test]
    fn hencky_stress_matches_linear_elasticity_at_small_strain() {
        let mat = Material::new(Model::METAL, E, NU, 1000.0);
        let state = PlasticState { yield_stress: 1e30, log_jp: 0.0 };
        let mut rng = Rng(77);
        for _ in 0..20 {
            let g = rng.mat(1.0);
            let delta = 1e-3;
            let strain = 0.5 * delta * (g + g.transpose());
            let tau = kirchhoff_stress(&mat, &(Mat3::IDENTITY + delta * g), &state);
            let want = 2.0 * mat.mu * strain
                + Mat3::from_diagonal(Vec3::splat(mat.lambda * trace(&strain)));
            let err = max_abs(&(tau - want)) / max_abs(&want);
            assert!(err < 1e-2, "relative error {err}");
        }
    }

    fn metal(yield_stress: f32, hardening: f32) -> Material {
        Material::new(Model::VonMises { yield_stress, hardening }, E, NU, 1000.0)
    }

    /// ‖ε̂‖ of F in f64, for independent checks of Δγ.
    fn deviatoric_strain_norm(f: &Mat3) -> f64 {
        let s = singular_values(f);
        let e = DVec3::new(s.x.ln(), s.y.ln(), s.z.ln());
        (e - DVec3::splat((e.x + e.y + e.z) / 3.0)).length()
    }

    #[test]
    fn von_mises_returns_onto_the_yield_surface_and_keeps_volume() {
        let tau_y = 1e3;
        let mat = metal(tau_y, 0.0);
        let mut rng = Rng(5);
        let mut yielded = 0;
        for _ in 0..200 {
            let s =
                Vec3::new(1.0 + 0.3 * rng.next(), 1.0 + 0.3 * rng.next(), 1.0 + 0.3 * rng.next());
            let f = rng.with_singular_values(s);
            let mut state = PlasticState::initial(&mat);
            let f_e = return_mapping(&mat, f, &mut state, DT);
            let tau = kirchhoff_stress(&mat, &f_e, &state);
            let dev = frobenius(&deviator(&tau));
            assert!(dev <= tau_y * (1.0 + 1e-3), "‖dev τ‖ = {dev} > τ_Y");
            if 2.0 * mat.mu as f64 * deviatoric_strain_norm(&f) > tau_y as f64 {
                yielded += 1;
                assert!((dev - tau_y).abs() < 1e-3 * tau_y, "not on the surface: {dev}");
            }
            let (j, j_e) = (f.determinant(), f_e.determinant());
            assert!((j - j_e).abs() < 1e-5 * j, "volume {j} → {j_e}");
        }
        assert!(yielded > 150, "the test must exercise plastic flow ({yielded})");
    }

    #[test]
    fn von_mises_is_elastic_below_yield() {
        let mat = metal(1e4, 0.5);
        let mut rng = Rng(6);
        for _ in 0..50 {
            // Strains of a few per cent stay under the 1e4 Pa yield stress; the rest are skipped.
            let s = Vec3::ONE + 0.04 * rng.vec3();
            let f = rng.with_singular_values(s);
            if 2.0 * mat.mu as f64 * deviatoric_strain_norm(&f) >= 1e4 {
                continue;
            }
            let mut state = PlasticState::initial(&mat);
            let f_e = return_mapping(&mat, f, &mut state, DT);
            assert_eq!(f_e, f);
            assert_eq!(state, PlasticState::initial(&mat));
        }
    }

    #[test]
    fn von_mises_hardening_raises_the_yield_stress_by_2_mu_xi_dgamma() {
        let (tau_y, xi) = (1e3, 0.5);
        let mat = metal(tau_y, xi);
        let f = Mat3::from_diagonal(Vec3::new(1.1, 0.95, 1.0));
        let dgamma = deviatoric_strain_norm(&f) - tau_y as f64 / (2.0 * mat.mu as f64);
        assert!(dgamma > 0.0);
        let mut state = PlasticState::initial(&mat);
        let (f_e, tau) = project_and_stress(&mat, f, &mut state, DT);
        let want = tau_y as f64 + 2.0 * mat.mu as f64 * xi as f64 * dgamma;
        assert!(
            (state.yield_stress as f64 - want).abs() < 1e-4 * want,
            "τ_Y = {}, want {want}",
            state.yield_stress
        );
        // The projection itself uses the yield stress from before hardening.
        assert!((frobenius(&deviator(&tau)) - tau_y).abs() < 1e-3 * tau_y);
        // The next, unchanged step is now elastic.
        let mut again = state;
        assert_eq!(return_mapping(&mat, f_e, &mut again, DT), f_e);
    }

    fn sand(friction_angle_deg: f32, cohesion: f32) -> Material {
        Material::new(Model::DruckerPrager { friction_angle_deg, cohesion }, E, NU, 1000.0)
    }

    /// ‖dev τ‖ + α tr τ of the Hencky stress of F: ≤ 0 inside the cone (no cohesion).
    fn cone_value(mat: &Material, alpha: f32, f: &Mat3) -> f32 {
        let state = PlasticState::default();
        let tau = kirchhoff_stress(mat, f, &state);
        frobenius(&deviator(&tau)) + alpha * trace(&tau)
    }

    #[test]
    fn drucker_prager_projects_onto_or_inside_the_cone() {
        let mat = sand(25.0, 0.0);
        let alpha = drucker_prager_alpha(25.0);
        let mut rng = Rng(11);
        let mut on_cone = 0;
        for _ in 0..300 {
            // Compressed on average, with shear of either size.
            let s = Vec3::new(
                0.97 + 0.08 * rng.next(),
                0.97 + 0.08 * rng.next(),
                0.97 + 0.08 * rng.next(),
            );
            let f = rng.with_singular_values(s);
            let mut state = PlasticState::initial(&mat);
            let f_e = return_mapping(&mat, f, &mut state, DT);
            let scale = 2.0 * mat.mu * 0.05;
            let after = cone_value(&mat, alpha, &f_e);
            assert!(after <= 1e-3 * scale, "outside the cone: {after}");
            if f.determinant() < 1.0 && cone_value(&mat, alpha, &f) > 0.0 {
                on_cone += 1;
                assert!(after.abs() <= 1e-3 * scale, "not on the cone: {after}");
                let (j, j_e) = (f.determinant(), f_e.determinant());
                assert!((j - j_e).abs() < 1e-5, "cone projection changed the volume");
                assert_eq!(state.log_jp, 0.0);
            }
        }
        assert!(on_cone > 50, "the test must exercise the cone projection ({on_cone})");
    }

    #[test]
    fn drucker_prager_expansion_projects_to_the_tip() {
        let mat = sand(25.0, 0.0);
        let mut rng = Rng(12);
        for _ in 0..50 {
            let s = Vec3::new(1.1, 1.02, 0.97) + 0.01 * rng.vec3();
            let f = rng.with_singular_values(s);
            let mut state = PlasticState::initial(&mat);
            let (f_e, tau) = project_and_stress(&mat, f, &mut state, DT);
            assert!(max_abs(&(f_e.transpose() * f_e - Mat3::IDENTITY)) < 1e-5, "{f_e:?}");
            assert!((f_e.determinant() - 1.0).abs() < 1e-5);
            assert!(max_abs(&tau) < 1e-2, "{tau:?}");
            assert!((state.log_jp - f.determinant().ln()).abs() < 1e-5, "{}", state.log_jp);
        }
    }

    #[test]
    fn drucker_prager_larger_friction_angle_holds_more_shear() {
        // tr ε = −0.03 with a pure shear a = 0.02 (‖ε̂‖ = 0.028): the cone at 20° admits
        // ‖ε̂‖ ≤ 0.0205, the one at 35° up to 0.0376.
        let (a, c) = (0.02f32, -0.01f32);
        let f = Mat3::from_diagonal(Vec3::new((c + a).exp(), (c - a).exp(), c.exp()));
        let shear_after = |phi: f32| {
            let mat = sand(phi, 0.0);
            let mut state = PlasticState::initial(&mat);
            let f_e = return_mapping(&mat, f, &mut state, DT);
            (f_e, deviatoric_strain_norm(&f_e))
        };
        let (f20, shear20) = shear_after(20.0);
        let (f35, shear35) = shear_after(35.0);
        assert_eq!(f35, f, "35° holds this shear elastically");
        assert!(f20 != f && shear20 < 0.021 && shear20 > 0.020, "{shear20}");
        assert!(shear35 > shear20);
    }

    #[test]
    fn drucker_prager_volume_correction_gives_back_stored_dilation() {
        let mat = sand(25.0, 0.0);
        let mut state = PlasticState::initial(&mat);
        // Expand 5 % per axis: tip, the volume gain is stored in ln J_P.
        let f_e = return_mapping(&mat, 1.05 * Mat3::IDENTITY, &mut state, DT);
        let stored = 3.0 * 1.05f32.ln();
        assert!(max_abs(&(f_e - Mat3::IDENTITY)) < 1e-6);
        assert!((state.log_jp - stored).abs() < 1e-6);
        // Compressing by less than that meets no elastic resistance and uses up the dilation.
        let (f_e, tau) = project_and_stress(&mat, 0.98 * f_e, &mut state, DT);
        assert!(max_abs(&(f_e - Mat3::IDENTITY)) < 1e-6 && max_abs(&tau) < 1e-2);
        let left = stored + 3.0 * 0.98f32.ln();
        assert!((state.log_jp - left).abs() < 1e-5, "{} vs {left}", state.log_jp);
        // Compressing further: F_E holds only the compression beyond the stored dilation.
        let f_e = return_mapping(&mat, 0.95 * f_e, &mut state, DT);
        let want_j = (left + 3.0 * 0.95f32.ln()).exp();
        assert!((f_e.determinant() - want_j).abs() < 1e-5, "{} vs {want_j}", f_e.determinant());
        assert_eq!(state.log_jp, 0.0);
        assert!(want_j > 0.93 && want_j < 0.95, "not the uncorrected 0.857: {want_j}");
    }

    #[test]
    fn drucker_prager_cohesion_moves_the_tip_into_tension() {
        let c = 0.01;
        let mat = sand(25.0, c);
        let mut state = PlasticState::initial(&mat);
        // A stretch below the tip is held elastically, in tension.
        let f = Mat3::from_diagonal(Vec3::splat(1.005));
        let (f_e, tau) = project_and_stress(&mat, f, &mut state, DT);
        assert_eq!(f_e, f);
        assert!(trace(&tau) > 0.0);
        // Past the tip the particle sits at ε = c·1 and keeps the excess in ln J_P.
        let f = Mat3::from_diagonal(Vec3::splat(1.05));
        let (f_e, _) = project_and_stress(&mat, f, &mut state, DT);
        assert!(max_abs(&(f_e - c.exp() * Mat3::IDENTITY)) < 1e-6);
        assert!((state.log_jp - 3.0 * (1.05f32.ln() - c)).abs() < 1e-6);
    }

    fn foam(yield_stress: f32, viscosity: f32, flow_index: f32) -> Material {
        Material::new(Model::HerschelBulkley { yield_stress, viscosity, flow_index }, E, NU, 1000.0)
    }

    /// A pure shear of ‖ε̂‖ = 0.0707: 2μ‖ε̂‖ ≈ 5.4 kPa.
    fn sheared() -> Mat3 {
        Mat3::from_diagonal(Vec3::new(0.05f32.exp(), (-0.05f32).exp(), 1.0))
    }

    #[test]
    fn herschel_bulkley_is_elastic_below_yield() {
        // √(2/3) τ_Y = 8.2 kPa > 5.4 kPa.
        let mat = foam(1e4, 10.0, 0.5);
        let mut state = PlasticState::initial(&mat);
        let f = Mat3::from_rotation_y(0.3) * sheared();
        assert_eq!(return_mapping(&mat, f, &mut state, DT), f);
        assert_eq!(state, PlasticState::initial(&mat));
    }

    #[test]
    fn herschel_bulkley_without_viscosity_is_perfectly_plastic() {
        let tau_y = 1e3;
        let f = Mat3::from_rotation_z(0.4) * sheared();
        for h in [1.0, 0.5, 2.0] {
            let mat = foam(tau_y, 1e-9, h);
            let mut state = PlasticState::initial(&mat);
            let f_e = return_mapping(&mat, f, &mut state, DT);
            // von Mises with the Herschel–Bulkley yield surface ‖s‖ = √(2/3) τ_Y.
            let vm = metal(SQRT_2_3 * tau_y, 0.0);
            let mut vm_state = PlasticState::initial(&vm);
            let want = return_mapping(&vm, f, &mut vm_state, DT);
            assert!(max_abs(&(f_e - want)) < 2e-6, "h = {h}: {f_e:?} vs {want:?}");
        }
    }

    #[test]
    fn herschel_bulkley_with_huge_viscosity_barely_flows() {
        let f = sheared();
        let before = deviatoric_strain_norm(&f);
        for h in [1.0, 0.5, 2.0] {
            let mat = foam(1e3, 1e12, h);
            let mut state = PlasticState::initial(&mat);
            let after = deviatoric_strain_norm(&return_mapping(&mat, f, &mut state, DT));
            assert!((before - after).abs() < 1e-6 * before, "h = {h}: {before} → {after}");
        }
        // A moderate viscosity does flow noticeably, so the check above can fail.
        let mat = foam(1e3, 10.0, 1.0);
        let after =
            deviatoric_strain_norm(&return_mapping(&mat, f, &mut PlasticState::initial(&mat), DT));
        assert!(after < 0.9 * before);
    }

    #[test]
    fn herschel_bulkley_viscosity_does_not_depend_on_compression() {
        // μ̂ comes from the volume-preserving b̄, so a pure volume change leaves the flow alone.
        let mat = foam(1e3, 10.0, 0.7);
        let remaining = |f: Mat3| {
            deviatoric_strain_norm(&return_mapping(&mat, f, &mut PlasticState::initial(&mat), DT))
        };
        let (free, compressed) = (remaining(sheared()), remaining(0.9 * sheared()));
        assert!(free < 0.9 * deviatoric_strain_norm(&sheared()), "it must flow: {free}");
        assert!((free - compressed).abs() < 1e-5 * free, "{free} vs {compressed}");
    }

    #[test]
    fn herschel_bulkley_flow_index_one_is_the_bingham_closed_form() {
        let mut rng = Rng(21);
        for _ in 0..200 {
            let y = 10f32.powf(4.0 * rng.next());
            let eta = 10f32.powf(3.0 * rng.next());
            let c = 10f32.powf(2.0 * rng.next());
            let bingham = y - y / (1.0 + eta / c);
            let ln_k = (c as f64 / eta as f64).ln();
            let general = (y as f64 * herschel_bulkley_log_root(ln_k, 1.0).exp()) as f32;
            assert!((general - bingham).abs() <= 1e-5 * y, "{general} vs {bingham}");
            let via_entry = herschel_bulkley_overstress(y, eta, 1.0, c);
            assert!((via_entry - bingham).abs() <= 1e-5 * y);
            // The general path is continuous through h = 1.
            let near = herschel_bulkley_overstress(y, eta, 1.0 + 1e-5, c);
            assert!((near - bingham).abs() <= 1e-3 * y, "{near} vs {bingham}");
        }
    }

    #[test]
    fn herschel_bulkley_scalar_equation_is_solved() {
        for ln_k in [-60.0, -10.0, -1.0, 0.0, 1.0, 10.0, 60.0] {
            for p in [0.05, 0.3, 1.0, 2.0, 7.0, 40.0] {
                let u = herschel_bulkley_log_root(ln_k, p);
                let residual = u.exp() + (ln_k + p * u).exp() - 1.0;
                assert!(u <= 0.0, "z = e^{u} > 1");
                assert!(residual.abs() < 1e-10, "ln k = {ln_k}, p = {p}: residual {residual}");
            }
        }
    }

    #[test]
    fn shear_thinning_flows_more_at_high_rates_and_less_at_low_rates() {
        let f = sheared();
        // η = 1 Pa·s^h: the Bingham step leaves a plastic rate of ~500 /s.
        let remaining = |h: f32| {
            let mat = foam(1e3, 1.0, h);
            deviatoric_strain_norm(&return_mapping(&mat, f, &mut PlasticState::initial(&mat), DT))
        };
        let (thin, bingham, thick) = (remaining(0.5), remaining(1.0), remaining(2.0));
        assert!(thin < bingham && bingham < thick, "{thin} {bingham} {thick}");
        // At η = 1e5 Pa·s^h the rate is ~0.05 /s and the order reverses (the scalar update).
        let (y, c) = (4.6e3, 7.7);
        let flowed = |h| y - herschel_bulkley_overstress(y, 1e5, h, c);
        assert!(flowed(0.5) < flowed(1.0) && flowed(1.0) < flowed(2.0));
    }

    #[test]
    fn snow_clamps_singular_values_and_tracks_jp() {
        let mat = Material::stomakhin_snow();
        let (lo, hi) = (1.0 - 2.5e-2, 1.0 + 7.5e-3);
        let mut rng = Rng(31);
        let mut state = PlasticState::initial(&mat);
        let mut f_e = Mat3::IDENTITY;
        for _ in 0..300 {
            let f = (Mat3::IDENTITY + rng.mat(0.03)) * f_e;
            let before = state.log_jp;
            f_e = return_mapping(&mat, f, &mut state, DT);
            let s = singular_values(&f_e);
            assert!(s.min_element() >= lo - 1e-6 && s.max_element() <= hi + 1e-6);
            let moved = (f.determinant() as f64 / f_e.determinant() as f64).ln();
            assert!(((state.log_jp - before) as f64 - moved).abs() < 1e-5, "ln J_P drifted");
        }
        assert!(state.log_jp.abs() > 1e-3, "the test must move volume into J_P");
    }

    #[test]
    fn snow_hardens_under_compression_and_softens_in_tension() {
        let mat = Material::stomakhin_snow();
        let f = Mat3::from_diagonal(Vec3::new(1.005, 0.99, 1.0));
        let norm = |log_jp: f32| {
            frobenius(&kirchhoff_stress(&mat, &f, &PlasticState { yield_stress: 0.0, log_jp }))
        };
        let at_rest = norm(0.0);
        let compressed = norm(0.9f32.ln());
        let stretched = norm(1.1f32.ln());
        // μ, λ scale by exp(ξ (1 − J_P)): e¹ at J_P = 0.9, e⁻¹ at J_P = 1.1.
        assert!((compressed / at_rest - 1f32.exp()).abs() < 1e-3, "{}", compressed / at_rest);
        assert!((stretched / at_rest - (-1f32).exp()).abs() < 1e-3);
        // Compressing F itself past θ_c moves the excess into J_P < 1 and stiffens the particle.
        let mut state = PlasticState::initial(&mat);
        let (f_e, tau) = project_and_stress(&mat, 0.95 * Mat3::IDENTITY, &mut state, DT);
        assert!(state.log_jp < 0.0);
        let unhardened = kirchhoff_stress(&mat, &f_e, &PlasticState::initial(&mat));
        assert!(frobenius(&tau) > 1.5 * frobenius(&unhardened));
    }

    fn plasticine(yield_stress: f32, softening: f32) -> Material {
        Material::new(Model::Plasticine { yield_stress, softening }, E, NU, 1000.0)
    }

    #[test]
    fn plasticine_softens_with_plastic_flow() {
        let (tau_y, softening) = (1e3, 1e4);
        let mat = plasticine(tau_y, softening);
        let f = Mat3::from_diagonal(Vec3::new(1.02, 0.99, 1.0));
        let dgamma = deviatoric_strain_norm(&f) - tau_y as f64 / (2.0 * mat.mu as f64);
        assert!(dgamma > 0.0);
        let mut state = PlasticState::initial(&mat);
        let (_, tau) = project_and_stress(&mat, f, &mut state, DT);
        let want = tau_y as f64 - softening as f64 * dgamma;
        assert!((state.yield_stress as f64 - want).abs() < 1e-3 * tau_y as f64);
        assert!(state.yield_stress > 0.0 && max_abs(&tau) > 0.0);
    }

    #[test]
    fn failed_plasticine_carries_no_stress() {
        let mat = plasticine(1e3, 1e7);
        let f = Mat3::from_diagonal(Vec3::new(1.05, 0.97, 1.0));
        let mut state = PlasticState::initial(&mat);
        assert!(frobenius(&kirchhoff_stress(&mat, &f, &state)) > 100.0, "intact: stressed");
        let (f_e, tau) = project_and_stress(&mat, f, &mut state, DT);
        assert!(state.has_failed(&mat), "τ_Y = {}", state.yield_stress);
        assert_eq!(tau, Mat3::ZERO);
        assert_eq!(kirchhoff_stress(&mat, &f_e, &state), Mat3::ZERO);
        // From then on F_E is the rotation of the motion (debris sheds strain) and τ stays zero.
        let mut rng = Rng(41);
        let mut f = f_e;
        for _ in 0..20 {
            let f_trial = (Mat3::IDENTITY + rng.mat(0.2)) * f;
            let (next, tau) = project_and_stress(&mat, f_trial, &mut state, DT);
            let (r, _) = crate::math::svd::polar(&f_trial);
            assert!(frobenius(&(next - r)) < 1e-5, "{next:?} vs {r:?}");
            assert!((next.determinant() - 1.0).abs() < 1e-4);
            assert_eq!(tau, Mat3::ZERO);
            assert_eq!(return_mapping(&mat, f_trial, &mut state, DT), next);
            f = next;
        }
    }

    #[test]
    fn fluid_keeps_only_its_volume_and_pushes_back_under_compression() {
        let mat = Material::new(Model::WATER, E, NU, 1000.0);
        let mut rng = Rng(51);
        for _ in 0..50 {
            let s =
                Vec3::new(1.0 + 0.2 * rng.next(), 1.0 + 0.2 * rng.next(), 1.0 + 0.2 * rng.next());
            let f = rng.with_singular_values(s);
            let j = f.determinant();
            let mut state = PlasticState::initial(&mat);
            let f_e = return_mapping(&mat, f, &mut state, DT);
            let want = Mat3::from_diagonal(Vec3::splat(j.cbrt()));
            assert!(max_abs(&(f_e - want)) < 1e-6, "{f_e:?}");
            let tau = kirchhoff_stress(&mat, &f_e, &state);
            // Compression → p > 0 → τ = −pJ I negative definite; expansion the reverse.
            let want_sign = if j < 1.0 { -1.0 } else { 1.0 };
            for d in [tau.x_axis.x, tau.y_axis.y, tau.z_axis.z] {
                assert!(d * want_sign > 0.0, "J = {j}, τ = {tau:?}");
            }
            assert_eq!(tau, Mat3::from_diagonal(Vec3::splat(tau.x_axis.x)));
        }
        assert!((mat.wave_speed() - (1e5f32 * 7.0 / 1000.0).sqrt()).abs() < 1e-4);
    }

    #[test]
    fn fused_and_separate_paths_agree() {
        let mut rng = Rng(61);
        for model in all_models() {
            let mat = Material::new(model, E, NU, 1000.0);
            let mut fused_state = PlasticState::initial(&mat);
            let mut state = fused_state;
            let mut f = Mat3::IDENTITY;
            for _ in 0..50 {
                let f_trial = (Mat3::IDENTITY + rng.mat(0.03)) * f;
                let (f_e, tau) = project_and_stress(&mat, f_trial, &mut fused_state, DT);
                let f_sep = return_mapping(&mat, f_trial, &mut state, DT);
                let tau_sep = kirchhoff_stress(&mat, &f_sep, &state);
                assert!(max_abs(&(f_e - f_sep)) < 1e-6, "{model:?}");
                let scale = max_abs(&tau).max(1e-2 * mat.mu);
                assert!(max_abs(&(tau - tau_sep)) < 1e-3 * scale, "{model:?}: {tau:?} {tau_sep:?}");
                assert!((fused_state.yield_stress - state.yield_stress).abs() < 1e-3);
                assert_eq!(fused_state.log_jp, state.log_jp);
                f = f_e;
            }
        }
    }

    #[test]
    fn no_model_produces_nan_for_any_finite_f() {
        let mut rng = Rng(71);
        let mut cases = vec![
            Mat3::ZERO,
            Mat3::IDENTITY,
            -Mat3::IDENTITY,
            Mat3::from_diagonal(Vec3::new(1.0, 1.0, -1.0)),
            Mat3::from_diagonal(Vec3::new(1e-20, 1.0, 1.0)),
            Mat3::from_diagonal(Vec3::new(1e3, 1e-3, 1.0)),
            Mat3::from_cols(Vec3::X, Vec3::X, Vec3::X),
            1e-9 * Mat3::IDENTITY,
        ];
        for _ in 0..200 {
            let f = rng.mat(2.0);
            cases.push(f);
            // Inverted.
            cases.push(Mat3::from_cols(-f.x_axis, f.y_axis, f.z_axis));
            // Near-singular: rank 1 and 2 plus noise.
            let (a, b) = (rng.vec3(), rng.rotation());
            cases.push(Mat3::from_cols(a, 0.5 * a, -a) + rng.mat(1e-7));
            cases.push(b * Mat3::from_diagonal(Vec3::new(1.3, 0.7, 1e-7 * rng.next())));
            cases.push(1e3 * rng.mat(1.0));
        }
        for model in all_models() {
            let mat = Material::new(model, E, NU, 1000.0);
            for f in &cases {
                let mut state = PlasticState::initial(&mat);
                let (f_e, tau) = project_and_stress(&mat, *f, &mut state, DT);
                let ok = f_e.is_finite() && tau.is_finite();
                assert!(
                    ok && state.yield_stress.is_finite() && state.log_jp.is_finite(),
                    "{model:?} F = {f:?}: F_E = {f_e:?}, τ = {tau:?}, {state:?}"
                );
                let mut s2 = PlasticState::initial(&mat);
                assert!(return_mapping(&mat, *f, &mut s2, DT).is_finite(), "{model:?} {f:?}");
                assert!(kirchhoff_stress(&mat, f, &s2).is_finite(), "{model:?} {f:?}");
                // Plastic models never hand back an inverted F_E.
                if !matches!(model, Model::FixedCorotated | Model::NeoHookean)
                    && !state.has_failed(&mat)
                {
                    assert!(f_e.determinant() > 0.0, "{model:?} F = {f:?}: F_E = {f_e:?}");
                }
            }
            // A long random walk keeps the state finite.
            let mut state = PlasticState::initial(&mat);
            let mut f = Mat3::IDENTITY;
            for _ in 0..500 {
                let (f_e, tau) =
                    project_and_stress(&mat, (Mat3::IDENTITY + rng.mat(0.3)) * f, &mut state, DT);
                assert!(f_e.is_finite() && tau.is_finite(), "{model:?}: {f_e:?} {state:?}");
                // Keep the walk's scale bounded for the elastic models, which do not project.
                f = if max_abs(&f_e) > 1e3 { Mat3::IDENTITY } else { f_e };
            }
        }
    }

    #[test]
    fn initial_state_takes_the_models_yield_stress() {
        for (model, want) in [
            (Model::METAL, 100.0),
            (Model::FOAM, 100.0),
            (Model::PLASTICINE, 100.0),
            (Model::SAND, 0.0),
        ] {
            let mat = Material::new(model, E, NU, 1000.0);
            assert_eq!(
                PlasticState::initial(&mat),
                PlasticState { yield_stress: want, log_jp: 0.0 }
            );
        }
    }
}
