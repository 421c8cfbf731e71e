//! Filling in defaults that depend on other keys (a model's parameters, a region's inheritance, the
//! frame time from the frame rate), so the resolved spec states every value the job uses.

use super::JobSpec;
use super::physics::{
    BoundaryKind, BoundarySpec, MaterialModel, MaterialSpec, SpaceFrame, SurfaceKind,
};
use super::resolved::{self, Physics, Region, RegionMotion, RegionShape};
use crate::physics::boundary::Surface;
use crate::physics::material::{Material, Model};

/// Young's modulus of a material that sets none (a soft jelly), Pa.
pub const DEFAULT_YOUNGS_MODULUS: f32 = 1e5;
/// Poisson's ratio of a material that sets none.
pub const DEFAULT_POISSON_RATIO: f32 = 0.3;
/// Density of a material that sets none, kg/m³.
pub const DEFAULT_DENSITY: f32 = 1000.0;
/// Wall thickness of a `walls` boundary that sets none, in grid nodes.
pub const DEFAULT_WALL_THICKNESS: u32 = 3;

/// The physics model's default parameters for a spec model (the defaults live in `physics`).
pub fn model_defaults(model: MaterialModel) -> Model {
    match model {
        MaterialModel::Elastic => Model::FixedCorotated,
        MaterialModel::NeoHookean => Model::NeoHookean,
        MaterialModel::Metal => Model::METAL,
        MaterialModel::Sand => Model::SAND,
        MaterialModel::Foam => Model::FOAM,
        MaterialModel::Paste => Model::PASTE,
        MaterialModel::Snow => Model::SNOW,
        MaterialModel::Plasticine => Model::PLASTICINE,
        MaterialModel::Fluid => Model::WATER,
    }
}

/// Sets every unset model parameter of `m` to `model`'s default, and clears none.
fn fill_model_parameters(m: &mut MaterialSpec, model: MaterialModel) {
    fn set(slot: &mut Option<f32>, v: f32) {
        slot.get_or_insert(v);
    }
    match model_defaults(model) {
        Model::FixedCorotated | Model::NeoHookean => {}
        Model::VonMises { yield_stress, hardening } => {
            set(&mut m.yield_stress, yield_stress);
            set(&mut m.hardening, hardening);
        }
        Model::DruckerPrager { friction_angle_deg, cohesion } => {
            set(&mut m.friction_angle_deg, friction_angle_deg);
            set(&mut m.cohesion, cohesion);
        }
        Model::HerschelBulkley { yield_stress, viscosity, flow_index } => {
            set(&mut m.yield_stress, yield_stress);
            set(&mut m.viscosity, viscosity);
            set(&mut m.flow_index, flow_index);
        }
        Model::Snow { critical_compression, critical_stretch, hardening } => {
            set(&mut m.critical_compression, critical_compression);
            set(&mut m.critical_stretch, critical_stretch);
            set(&mut m.hardening, hardening);
        }
        Model::Plasticine { yield_stress, softening } => {
            set(&mut m.yield_stress, yield_stress);
            set(&mut m.softening, softening);
        }
        Model::Fluid { bulk_modulus, gamma } => {
            set(&mut m.bulk_modulus, bulk_modulus);
            set(&mut m.gamma, gamma);
        }
    }
}

/// Tiles along each side of the domain's floor for a `[render.ground]` that sets no `tile_size`.
pub const DEFAULT_GROUND_TILES: f32 = 8.0;

/// What `[render.ground]` takes where it sets no value; they follow from `[simulation]` and the
/// walls, so they are worked out from the spec.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundDefaults {
    pub tile_size: f32,
    pub extent: [f32; 4],
    pub height: f32,
}

/// The ground's defaults: tiles of `domain_size / 8` over the whole floor of the domain, at the
/// top of the floor wall. The walls are `simulation.walls` nodes thick unless a `walls` boundary
/// replaces them (the thickest one counts); grid node k sits at k·dx and nodes below the
/// thickness are wall, so the floor's top node is at (thickness − 1)·dx, and that is where the
/// centres of particles resting on it settle. Without walls the ground lies at z = 0.
pub fn ground_defaults(spec: &JobSpec) -> GroundDefaults {
    let sim = spec.simulation.clone().unwrap_or_default();
    let walls = spec
        .boundary
        .iter()
        .filter(|b| b.kind == BoundaryKind::Walls)
        .map(|b| b.thickness.unwrap_or(DEFAULT_WALL_THICKNESS))
        .max()
        .unwrap_or(sim.walls);
    let l = sim.domain_size;
    let dx = l / sim.grid_resolution.max(1) as f32;
    let height = walls.saturating_sub(1) as f32 * dx;
    GroundDefaults { tile_size: l / DEFAULT_GROUND_TILES, extent: [0.0, l, 0.0, l], height }
}

/// Fills every default of a validated spec in place.
pub fn resolve(spec: &mut JobSpec) {
    let defaults = ground_defaults(spec);
    if let Some(g) = spec.render.ground.as_mut() {
        g.tile_size.get_or_insert(defaults.tile_size);
        g.extent.get_or_insert(defaults.extent);
        g.height.get_or_insert(defaults.height);
    }
    let Some(material) = spec.material.as_mut() else { return };
    let model = material.model.unwrap_or(MaterialModel::Elastic);
    material.model = Some(model);
    material.youngs_modulus.get_or_insert(DEFAULT_YOUNGS_MODULUS);
    material.poisson_ratio.get_or_insert(DEFAULT_POISSON_RATIO);
    material.density.get_or_insert(DEFAULT_DENSITY);
    fill_model_parameters(material, model);
    let parent = MaterialSpec { region: Vec::new(), ..material.clone() };
    let scene_motion = [spec.scene.velocity, spec.scene.angular_velocity];
    for region in &mut material.region {
        // A region with a motion of its own states both parts; one that sets neither moves with
        // the whole selection and is left as written (its hash does not change).
        if region.velocity.is_some() || region.angular_velocity.is_some() {
            for (slot, from) in
                [&mut region.velocity, &mut region.angular_velocity].into_iter().zip(scene_motion)
            {
                slot.get_or_insert(from.unwrap_or_default());
            }
        }
        let region_model = *region.model.get_or_insert(model);
        region.youngs_modulus = region.youngs_modulus.or(parent.youngs_modulus);
        region.poisson_ratio = region.poisson_ratio.or(parent.poisson_ratio);
        region.density = region.density.or(parent.density);
        region.frame.get_or_insert(SpaceFrame::Sim);
        if region_model == model {
            // Same model: the section's parameters are the region's defaults.
            for (slot, from) in region.model_slots().into_iter().zip(parent.model_values()) {
                if slot.is_none() {
                    *slot = from;
                }
            }
        } else {
            fill_model_parameters(region, region_model);
        }
    }

    let fps = spec.output.fps;
    let sim = spec.simulation.get_or_insert_with(Default::default);
    sim.frame_dt.get_or_insert(1.0 / fps);

    for b in &mut spec.boundary {
        let (required, optional) = b.kind.keys();
        let accepts = |k: &str| required.contains(&k) || optional.contains(&k);
        if b.kind == BoundaryKind::Walls {
            b.thickness.get_or_insert(DEFAULT_WALL_THICKNESS);
            // The same walls as `simulation.walls` gives: PhysGaussian's `bounding_box`, which
            // removes only motion into a wall.
            b.surface.get_or_insert(SurfaceKind::Separate);
        }
        if accepts("surface") {
            b.surface.get_or_insert(SurfaceKind::Slip);
        }
        if b.kind == BoundaryKind::Impulse {
            b.substeps.get_or_insert(1);
        }
        if b.kind == BoundaryKind::Rotate {
            b.angular_speed.get_or_insert(0.0);
            b.translation_speed.get_or_insert(0.0);
        }
        if accepts("velocity") && b.kind != BoundaryKind::Translate {
            b.velocity.get_or_insert([0.0; 3]);
        }
    }
}

/// The physics of a spec that [`resolve`] has filled in, as types without optional values;
/// `None` when the spec has no `[material]` (nothing to simulate).
pub fn physics(spec: &JobSpec) -> Option<Physics> {
    let material = spec.material.as_ref()?;
    let sim = spec.simulation.clone().unwrap_or_default();
    let mut materials = vec![material_of(material)];
    materials.extend(material.region.iter().map(material_of));
    let regions = material
        .region
        .iter()
        .map(|r| Region {
            frame: r.frame.unwrap_or_default(),
            center: r.center.unwrap_or_default(),
            shape: match (r.half_size, r.radius) {
                (Some(half_size), _) => RegionShape::Box { half_size },
                (None, radius) => RegionShape::Sphere { radius: radius.unwrap_or(0.0) },
            },
            motion: match (r.velocity, r.angular_velocity) {
                (None, None) => None,
                (velocity, angular_velocity) => Some(RegionMotion {
                    velocity: velocity.unwrap_or_default(),
                    angular_velocity: angular_velocity.unwrap_or_default(),
                }),
            },
        })
        .collect();
    let simulation = resolved::Simulation {
        backend: sim.backend,
        grid_resolution: sim.grid_resolution,
        domain_size: sim.domain_size,
        substep_dt: sim.substep_dt,
        frame_dt: sim.frame_dt.unwrap_or(1.0 / spec.output.fps),
        gravity: sim.gravity,
        grid_velocity_damping: sim.grid_velocity_damping,
        rpic_damping: sim.rpic_damping,
        kinematics: sim.kinematics,
        cfl: sim.cfl,
        walls: sim.walls,
        checkpoint_every: sim.checkpoint_every,
        keep_checkpoints: sim.keep_checkpoints,
    };
    Some(Physics {
        materials,
        regions,
        simulation,
        boundaries: spec.boundary.iter().map(boundary_of).collect(),
        fill: spec.scene.fill.clone(),
    })
}

/// The physics material of a resolved `[material]` section or region.
fn material_of(m: &MaterialSpec) -> Material {
    let value = |v: Option<f32>, d: f32| v.unwrap_or(d);
    let model = match model_defaults(m.model.unwrap_or(MaterialModel::Elastic)) {
        Model::VonMises { yield_stress, hardening } => Model::VonMises {
            yield_stress: value(m.yield_stress, yield_stress),
            hardening: value(m.hardening, hardening),
        },
        Model::DruckerPrager { friction_angle_deg, cohesion } => Model::DruckerPrager {
            friction_angle_deg: value(m.friction_angle_deg, friction_angle_deg),
            cohesion: value(m.cohesion, cohesion),
        },
        Model::HerschelBulkley { yield_stress, viscosity, flow_index } => Model::HerschelBulkley {
            yield_stress: value(m.yield_stress, yield_stress),
            viscosity: value(m.viscosity, viscosity),
            flow_index: value(m.flow_index, flow_index),
        },
        Model::Snow { critical_compression, critical_stretch, hardening } => Model::Snow {
            critical_compression: value(m.critical_compression, critical_compression),
            critical_stretch: value(m.critical_stretch, critical_stretch),
            hardening: value(m.hardening, hardening),
        },
        Model::Plasticine { yield_stress, softening } => Model::Plasticine {
            yield_stress: value(m.yield_stress, yield_stress),
            softening: value(m.softening, softening),
        },
        Model::Fluid { bulk_modulus, gamma } => Model::Fluid {
            bulk_modulus: value(m.bulk_modulus, bulk_modulus),
            gamma: value(m.gamma, gamma),
        },
        elastic => elastic,
    };
    Material::new(
        model,
        value(m.youngs_modulus, DEFAULT_YOUNGS_MODULUS),
        value(m.poisson_ratio, DEFAULT_POISSON_RATIO),
        value(m.density, DEFAULT_DENSITY),
    )
}

/// A `[[boundary]]` entry as its kind's values. `validate` has checked that every key the kind
/// requires is present, and [`resolve`] filled the optional ones, so the fallbacks below only
/// name the values of an absent key.
fn boundary_of(b: &BoundarySpec) -> resolved::Boundary {
    use resolved::BoundaryKind as K;
    let v3 = |v: Option<[f32; 3]>| v.unwrap_or_default();
    let num = |v: Option<f32>| v.unwrap_or(0.0);
    let up = |v: Option<[f32; 3]>| v.unwrap_or([0.0, 0.0, 1.0]);
    let surface = match b.surface.unwrap_or_default() {
        SurfaceKind::Sticky => Surface::Sticky,
        SurfaceKind::Slip => Surface::Slip,
        SurfaceKind::Separate => Surface::Separate,
        SurfaceKind::Friction => Surface::Friction(num(b.friction)),
    };
    let kind = match b.kind {
        BoundaryKind::Walls => {
            K::Walls { thickness: b.thickness.unwrap_or(DEFAULT_WALL_THICKNESS), surface }
        }
        BoundaryKind::Surface => K::Surface {
            center: v3(b.center),
            normal: up(b.normal),
            surface,
            velocity: v3(b.velocity),
        },
        BoundaryKind::Sphere => K::Sphere {
            center: v3(b.center),
            radius: num(b.radius),
            surface,
            velocity: v3(b.velocity),
        },
        BoundaryKind::Cuboid => K::Cuboid {
            center: v3(b.center),
            half_size: v3(b.half_size),
            velocity: v3(b.velocity),
            reset: b.reset == Some(true),
        },
        BoundaryKind::Impulse => K::Impulse {
            center: v3(b.center),
            half_size: v3(b.half_size),
            push: match b.delta_v {
                Some(dv) => resolved::Push::DeltaV(dv),
                None => resolved::Push::Force(v3(b.force)),
            },
            substeps: b.substeps.unwrap_or(1),
        },
        BoundaryKind::Translate => K::Translate {
            center: v3(b.center),
            half_size: v3(b.half_size),
            velocity: v3(b.velocity),
        },
        BoundaryKind::Rotate => K::Rotate {
            center: v3(b.center),
            normal: up(b.normal),
            radius: num(b.radius),
            half_height: num(b.half_height),
            angular_speed: num(b.angular_speed),
            translation_speed: num(b.translation_speed),
        },
        BoundaryKind::Release => K::Release {
            normal: up(b.normal),
            start_position: num(b.start_position),
            end_position: num(b.end_position),
            layers: b.layers.unwrap_or(1),
        },
    };
    resolved::Boundary {
        frame: b.frame,
        start_time: b.start_time,
        end_time: b.end_time.unwrap_or(f32::INFINITY),
        kind,
    }
}

#[cfg(test)]
mod tests {
    use crate::spec::parse;
    use crate::spec::physics::{MaterialModel, SurfaceKind};

    #[test]
    fn resolution_fills_model_defaults_and_region_inheritance() {
        let text = "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[output]\nfps = 25\n[material]\nmodel = \"metal\"\nE = 2e5\n\
                    [[material.region]]\ncenter = [1, 1, 1]\nradius = 0.2\nyield_stress = 5.0\n\
                    [[material.region]]\ncenter = [1, 1, 1]\nradius = 0.2\nmodel = \"sand\"\n\
                    [[boundary]]\nkind = \"sphere\"\ncenter = [1, 1, 0]\nradius = 0.3\n";
        let spec = parse(text, "j").unwrap();
        let m = spec.material.as_ref().unwrap();
        assert_eq!(
            (m.youngs_modulus, m.poisson_ratio, m.density),
            (Some(2e5), Some(0.3), Some(1000.0))
        );
        assert!(m.yield_stress.is_some() && m.hardening.is_some());
        let same = &m.region[0];
        assert_eq!(
            (same.model, same.yield_stress, same.hardening),
            (Some(MaterialModel::Metal), Some(5.0), m.hardening)
        );
        assert_eq!(same.youngs_modulus, Some(2e5));
        let sand = &m.region[1];
        assert!(sand.friction_angle_deg.is_some() && sand.yield_stress.is_none(), "{sand:?}");
        let sim = spec.simulation.as_ref().unwrap();
        assert_eq!(sim.frame_dt, Some(1.0 / 25.0));
        assert_eq!(spec.boundary[0].surface, Some(SurfaceKind::Slip));
        // Resolving is idempotent: the resolved text parses to the same spec.
        assert_eq!(parse(&toml::to_string(&spec).unwrap(), "r").unwrap(), spec);
    }

    #[test]
    fn a_region_with_a_motion_of_its_own_states_both_parts() {
        use crate::spec::resolved::RegionMotion;
        let text = "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n\
                    velocity = [1.0, 0.0, 0.5]\nangular_velocity = [0.0, 0.0, 2.0]\n\
                    [material]\nmodel = \"elastic\"\n\
                    [[material.region]]\ncenter = [1, 1, 1]\nradius = 0.2\n\
                    [[material.region]]\ncenter = [1, 1, 1]\nradius = 0.2\nvelocity = [0, 0, 3]\n\
                    [[material.region]]\ncenter = [1, 1, 1]\nradius = 0.2\n\
                    angular_velocity = [4, 0, 0]\n";
        let spec = parse(text, "j").unwrap();
        let regions = &spec.material.as_ref().unwrap().region;
        // Moving with the whole selection is stated by `[scene]`; nothing is added.
        assert_eq!((regions[0].velocity, regions[0].angular_velocity), (None, None));
        // The part a region leaves unset is the scene's.
        assert_eq!(regions[1].velocity, Some([0.0, 0.0, 3.0]));
        assert_eq!(regions[1].angular_velocity, Some([0.0, 0.0, 2.0]));
        assert_eq!(regions[2].velocity, Some([1.0, 0.0, 0.5]));
        assert_eq!(regions[2].angular_velocity, Some([4.0, 0.0, 0.0]));
        let resolved = toml::to_string(&spec).unwrap();
        assert!(resolved.contains("angular_velocity = [0.0, 0.0, 2.0]"), "{resolved}");
        assert_eq!(parse(&resolved, "r").unwrap(), spec);
        let physics = super::physics(&spec).unwrap();
        assert_eq!(physics.regions[0].motion, None);
        assert_eq!(
            physics.regions[1].motion,
            Some(RegionMotion { velocity: [0.0, 0.0, 3.0], angular_velocity: [0.0, 0.0, 2.0] })
        );
        // Without `[scene]` motion the unset part is at rest.
        let still = parse(
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[material]\nmodel = \"elastic\"\n\
             [[material.region]]\ncenter = [1, 1, 1]\nradius = 0.2\nvelocity = [0, 0, 3]\n",
            "j",
        )
        .unwrap();
        assert_eq!(still.material.unwrap().region[0].angular_velocity, Some([0.0; 3]));
    }

    #[test]
    fn the_ground_defaults_to_the_whole_floor_on_top_of_the_floor_wall() {
        let ground = |text: &str| {
            let spec = parse(
                &format!(
                    "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[render.ground]\n{text}"
                ),
                "j",
            )
            .unwrap();
            spec.render.ground.unwrap()
        };
        // No physics: the default domain [0, 2]³ with 64 nodes per axis and walls 3 thick.
        let g = ground("");
        assert_eq!(
            (g.tile_size, g.extent, g.height),
            (Some(0.25), Some([0.0, 2.0, 0.0, 2.0]), Some(2.0 * 2.0 / 64.0))
        );
        let g = ground(
            "[material]\nmodel = \"elastic\"\n[simulation]\ndomain_size = 4.0\ngrid_resolution = 32\nwalls = 1\n",
        );
        assert_eq!(
            (g.tile_size, g.extent, g.height),
            (Some(0.5), Some([0.0, 4.0, 0.0, 4.0]), Some(0.0))
        );
        // A `walls` boundary replaces the implicit walls.
        let g = ground(
            "[material]\nmodel = \"elastic\"\n[simulation]\ngrid_resolution = 32\n[[boundary]]\nkind = \"walls\"\nthickness = 5\n",
        );
        assert_eq!(g.height, Some(4.0 * 2.0 / 32.0));
        let g = ground("[material]\nmodel = \"elastic\"\n[simulation]\nwalls = 0\n");
        assert_eq!(g.height, Some(0.0));
        // What is set is kept.
        let g = ground("tile_size = 0.1\nextent = [0.5, 1.5, 0.5, 1.5]\nheight = 0.3\n");
        assert_eq!(
            (g.tile_size, g.extent, g.height),
            (Some(0.1), Some([0.5, 1.5, 0.5, 1.5]), Some(0.3))
        );
        // Without the table nothing is added, so such a spec resolves and hashes as before.
        let spec = parse("[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n", "j").unwrap();
        assert!(spec.render.ground.is_none());
        assert!(!serde_json::to_string(&spec).unwrap().contains("\"ground\""));
    }

    #[test]
    fn explicit_walls_default_to_the_implicit_walls_surface() {
        use crate::physics::boundary::Surface;
        let walls = |text: &str| {
            let spec =
                parse(&format!("[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n{text}"), "j")
                    .unwrap();
            super::physics(&spec).unwrap().boundaries.iter().find_map(|b| match b.kind {
                crate::spec::resolved::BoundaryKind::Walls { surface, .. } => Some(surface),
                _ => None,
            })
        };
        let explicit = walls("[material]\nmodel = \"elastic\"\n[[boundary]]\nkind = \"walls\"\n");
        assert_eq!(explicit, Some(Surface::Separate));
        let chosen = walls(
            "[material]\nmodel = \"elastic\"\n[[boundary]]\nkind = \"walls\"\nsurface = \"slip\"\n",
        );
        assert_eq!(chosen, Some(Surface::Slip));
    }
}
