//! What a task's robot looks like, for drawing it: the model's geoms (shape, size, colour) and
//! their world poses at a moment. Read from MuJoCo's model and kinematics; the recorder turns
//! them into 3-D primitives. Meshes, height fields and signed-distance geoms have no primitive
//! and are left out (none of the built-in locomotion models uses them for the robot).

use mujoco_rs::prelude::MjtGeomBase;
use serde::{Deserialize, Serialize};

/// A geom's shape, in the model's units (metres), centred on the geom's frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum GeomShape {
    /// A plane in the frame's x-y, drawn as a rectangle of these half sizes (MuJoCo's size 0
    /// for an infinite plane is drawn at `PLANE_HALF_SIZE`).
    Plane {
        /// Half size along x and y.
        half_sizes: [f32; 2],
    },
    /// A sphere.
    Sphere {
        /// Radius.
        radius: f32,
    },
    /// A capsule along the frame's z axis.
    Capsule {
        /// Radius.
        radius: f32,
        /// Half the length of the cylinder part.
        half_length: f32,
    },
    /// A cylinder along the frame's z axis.
    Cylinder {
        /// Radius.
        radius: f32,
        /// Half the length.
        half_length: f32,
    },
    /// An ellipsoid.
    Ellipsoid {
        /// Semi-axes along x, y and z.
        radii: [f32; 3],
    },
    /// A box.
    Box {
        /// Half sizes along x, y and z.
        half_sizes: [f32; 3],
    },
}

/// The half size an infinite plane is drawn with, metres.
pub const PLANE_HALF_SIZE: f32 = 20.0;

/// One drawable geom.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Geom {
    /// The geom's name in the model, or `geom_<id>` for an unnamed one.
    pub name: String,
    /// Its shape.
    pub shape: GeomShape,
    /// Its colour (the material's where it has one), RGBA in [0, 1].
    pub rgba: [f32; 4],
    /// Attached to the world body (the floor): its pose never changes.
    pub fixed: bool,
}

/// A model's drawable geoms, in model order.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Scene {
    /// The geoms.
    pub geoms: Vec<Geom>,
    /// Each geom's id in the model (to read its pose).
    pub ids: Vec<usize>,
}

/// World poses of a scene's geoms at one moment, one per geom of the [`Scene`] in its order.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GeomPoses {
    /// Positions, metres.
    pub positions: Vec<[f32; 3]>,
    /// Orientations as unit quaternions (x, y, z, w).
    pub rotations: Vec<[f32; 4]>,
}

impl GeomShape {
    /// The shape of a MuJoCo geom of type `kind` with size parameters `size`; None for the
    /// types without a primitive (height field, mesh, SDF).
    pub fn of_mujoco(kind: MjtGeomBase, size: [f64; 3]) -> Option<Self> {
        let s = size.map(|v| v as f32);
        Some(match kind {
            MjtGeomBase::mjGEOM_PLANE => GeomShape::Plane {
                half_sizes: [s[0], s[1]].map(|h| if h > 0.0 { h } else { PLANE_HALF_SIZE }),
            },
            MjtGeomBase::mjGEOM_SPHERE => GeomShape::Sphere { radius: s[0] },
            MjtGeomBase::mjGEOM_CAPSULE => GeomShape::Capsule {
                radius: s[0],
                half_length: s[1],
            },
            MjtGeomBase::mjGEOM_ELLIPSOID => GeomShape::Ellipsoid { radii: s },
            MjtGeomBase::mjGEOM_CYLINDER => GeomShape::Cylinder {
                radius: s[0],
                half_length: s[1],
            },
            MjtGeomBase::mjGEOM_BOX => GeomShape::Box { half_sizes: s },
            MjtGeomBase::mjGEOM_HFIELD | MjtGeomBase::mjGEOM_MESH | MjtGeomBase::mjGEOM_SDF => {
                return None;
            }
        })
    }
}

/// The unit quaternion (x, y, z, w) of a row-major 3 x 3 rotation matrix (MuJoCo's `xmat`).
pub fn quaternion_of(m: &[f64; 9]) -> [f32; 4] {
    let r = nalgebra::Matrix3::from_row_slice(m);
    let q = nalgebra::UnitQuaternion::from_matrix(&r);
    [q.i as f32, q.j as f32, q.k as f32, q.w as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hopper's robot: its four body geoms and the floor; reading the poses leaves the
    /// trajectory exactly as it is.
    #[test]
    fn hopper_is_drawn_at_its_state_without_changing_it() {
        use crate::task::Task;
        let mut plain = crate::task::make("hopper").expect("hopper");
        let mut drawn = crate::task::make("hopper").expect("hopper");
        let scene = drawn.scene().expect("scene");
        let moving: Vec<&str> = scene
            .geoms
            .iter()
            .filter(|g| !g.fixed)
            .map(|g| g.name.as_str())
            .collect();
        assert_eq!(moving.len(), 4, "{moving:?}");
        assert!(
            scene
                .geoms
                .iter()
                .any(|g| g.fixed && matches!(g.shape, GeomShape::Plane { .. }))
        );
        let (o1, o2) = (
            plain.reset(3).expect("reset"),
            drawn.reset(3).expect("reset"),
        );
        assert_eq!(o1, o2);
        let torso = scene
            .geoms
            .iter()
            .position(|g| g.name.contains("torso"))
            .expect("torso");
        for t in 0..40 {
            let poses = drawn.geom_poses().expect("poses");
            assert_eq!(poses.positions.len(), scene.geoms.len());
            for q in &poses.rotations {
                let n: f32 = q.iter().map(|v| v * v).sum();
                assert!((n - 1.0).abs() < 1e-5, "{q:?}");
            }
            // The torso's centre is the observation's height (qpos[1]) above the floor at the start.
            if t == 0 {
                assert!((poses.positions[torso][2] - 1.25).abs() < 0.05, "{poses:?}");
            }
            let a = [((t as f64) * 0.7).sin(), 0.3, -0.2];
            let (s1, s2) = (plain.step(&a).expect("step"), drawn.step(&a).expect("step"));
            assert_eq!(s1.obs, s2.obs, "step {t}");
            if s1.terminated {
                break;
            }
        }
    }

    #[test]
    fn mujoco_types_map_to_primitives_and_rotations_to_unit_quaternions() {
        assert_eq!(
            GeomShape::of_mujoco(MjtGeomBase::mjGEOM_CAPSULE, [0.05, 0.2, 0.0]),
            Some(GeomShape::Capsule {
                radius: 0.05,
                half_length: 0.2
            })
        );
        assert_eq!(
            GeomShape::of_mujoco(MjtGeomBase::mjGEOM_PLANE, [0.0, 0.0, 0.1]),
            Some(GeomShape::Plane {
                half_sizes: [PLANE_HALF_SIZE; 2]
            })
        );
        assert_eq!(
            GeomShape::of_mujoco(MjtGeomBase::mjGEOM_MESH, [1.0; 3]),
            None,
            "a mesh"
        );
        assert_eq!(
            quaternion_of(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
            [0.0, 0.0, 0.0, 1.0]
        );
        // 90 degrees about z: x -> y.
        let q = quaternion_of(&[0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let h = std::f32::consts::FRAC_1_SQRT_2;
        for (a, b) in q.iter().zip([0.0, 0.0, h, h]) {
            assert!((a - b).abs() < 1e-6, "{q:?}");
        }
    }
}
