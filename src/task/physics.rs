//! One MuJoCo model with its data, and the stepping verbs the tasks need. Each task instance
//! owns its model (the disable-actuation forward pass of dm_control mutates the model's options).

use mujoco_rs::mujoco_c::mjtDisableBit;
use mujoco_rs::prelude::{MjData, MjModel, MjtObjBase};

use super::TaskError;
use super::scene::{Geom, GeomPoses, GeomShape, Scene, quaternion_of};

/// A compiled model and its simulation state.
pub(crate) struct Physics {
    data: MjData<Box<MjModel>>,
}

impl Physics {
    /// Wraps a compiled model with fresh data.
    pub(crate) fn new(model: MjModel) -> Result<Self, TaskError> {
        let data = MjData::try_new(Box::new(model))
            .map_err(|e| TaskError::Model(format!("allocating MuJoCo data: {e}")))?;
        Ok(Self { data })
    }

    /// A copy of the model with fresh data (cheaper than compiling the XML again).
    pub(crate) fn try_clone(&self) -> Result<Self, TaskError> {
        Self::new(self.data.model().clone())
    }

    pub(crate) fn model(&self) -> &MjModel {
        self.data.model()
    }

    pub(crate) fn nq(&self) -> usize {
        self.model().ffi().nq as usize
    }

    pub(crate) fn nv(&self) -> usize {
        self.model().ffi().nv as usize
    }

    pub(crate) fn nu(&self) -> usize {
        self.model().ffi().nu as usize
    }

    pub(crate) fn timestep(&self) -> f64 {
        self.model().opt().timestep
    }

    pub(crate) fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    pub(crate) fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    pub(crate) fn qpos_mut(&mut self) -> &mut [f64] {
        self.data.qpos_mut()
    }

    pub(crate) fn qvel_mut(&mut self) -> &mut [f64] {
        self.data.qvel_mut()
    }

    pub(crate) fn ctrl(&self) -> &[f64] {
        self.data.ctrl()
    }

    pub(crate) fn ncon(&self) -> usize {
        self.data.ncon().max(0) as usize
    }

    /// `mj_resetData`: the model's default state, time 0, zero controls and warm start.
    pub(crate) fn reset_data(&mut self) {
        self.data.reset();
    }

    /// `mj_forward`.
    pub(crate) fn forward(&mut self) {
        self.data.forward();
    }

    /// dm_control's `Physics.after_reset`: `mj_forward` with actuation disabled.
    pub(crate) fn forward_without_actuation(&mut self) {
        let flag = mjtDisableBit::mjDSBL_ACTUATION as i32;
        let before = self.data.model_opt_mut().disableflags;
        self.data.model_opt_mut().disableflags = before | flag;
        self.data.forward();
        self.data.model_opt_mut().disableflags = before;
    }

    /// Writes the control vector.
    pub(crate) fn set_ctrl(&mut self, ctrl: &[f64]) {
        self.data.ctrl_mut().copy_from_slice(ctrl);
    }

    /// gymnasium's `mujoco.mj_step(model, data, nstep=n)`.
    pub(crate) fn step(&mut self, n: usize) {
        for _ in 0..n {
            self.data.step();
        }
    }

    /// dm_control's legacy `Physics.step(n)` for non-RK4 integrators: `mj_step2`, then
    /// `mj_step(n - 1)`, then `mj_step1`, so that position- and velocity-dependent quantities
    /// (sensors, body frames) are in sync with the new state when the observation is read.
    pub(crate) fn step_legacy(&mut self, n: usize) {
        self.data.step2();
        for _ in 1..n {
            self.data.step();
        }
        self.data.step1();
    }

    /// The id of a named object, or a clear error naming it.
    pub(crate) fn id(&self, kind: MjtObjBase, name: &str) -> Result<usize, TaskError> {
        self.model()
            .name_to_id(kind, name)
            .ok_or_else(|| TaskError::Model(format!("the model has no {kind:?} named {name}")))
    }

    /// The model's drawable geoms (see [`super::scene`]).
    pub(crate) fn scene(&self) -> Scene {
        let m = self.model();
        let (kinds, sizes, rgba) = (m.geom_type(), m.geom_size(), m.geom_rgba());
        let (materials, mat_rgba, bodies) = (m.geom_matid(), m.mat_rgba(), m.geom_bodyid());
        let mut scene = Scene::default();
        for id in 0..kinds.len() {
            let Some(shape) = GeomShape::of_mujoco(kinds[id], sizes[id]) else {
                continue;
            };
            // MuJoCo draws a geom in its own rgba when it was given one (not the default
            // grey), else in its material's.
            let color = usize::try_from(materials[id])
                .ok()
                .filter(|_| rgba[id] == [0.5, 0.5, 0.5, 1.0])
                .and_then(|k| mat_rgba.get(k))
                .unwrap_or(&rgba[id]);
            let name = m
                .id_to_name(MjtObjBase::mjOBJ_GEOM, id)
                .filter(|n| !n.is_empty())
                .map_or_else(|| format!("geom_{id}"), str::to_string);
            scene.geoms.push(Geom {
                name,
                shape,
                rgba: *color,
                fixed: bodies[id] == 0,
            });
            scene.ids.push(id);
        }
        scene
    }

    /// The world poses of geoms `ids` at the current state. The kinematics are computed for
    /// it (after `mj_step` they lag the state by one integration step); that changes no
    /// state, since every step computes them again first.
    pub(crate) fn geom_poses(&mut self, ids: &[usize]) -> GeomPoses {
        self.data.kinematics();
        let (xpos, xmat) = (self.data.geom_xpos(), self.data.geom_xmat());
        let mut poses = GeomPoses::default();
        for &id in ids {
            if let (Some(p), Some(r)) = (xpos.get(id), xmat.get(id)) {
                poses.positions.push(p.map(|v| v as f32));
                poses.rotations.push(quaternion_of(r));
            }
        }
        poses
    }

    /// Position of body `id` in the world frame.
    pub(crate) fn body_xpos(&self, id: usize) -> [f64; 3] {
        self.data.xpos()[id]
    }

    /// Orientation of body `id` as a row-major 3x3 matrix.
    pub(crate) fn body_xmat(&self, id: usize) -> [f64; 9] {
        self.data.xmat()[id]
    }

    /// The readings of sensor `id`.
    pub(crate) fn sensor(&self, id: usize) -> &[f64] {
        let adr = self.model().sensor_adr()[id] as usize;
        let dim = self.model().sensor_dim()[id] as usize;
        &self.data.sensordata()[adr..adr + dim]
    }

    /// Actuator activations (`data.act`).
    pub(crate) fn act(&self) -> &[f64] {
        self.data.act()
    }
}
