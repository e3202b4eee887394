//! The MuJoCo model files of the tasks, embedded at build time from the wheels that
//! `make deps` downloads (gymnasium 1.2.3 and dm-control 1.0.50 on PyPI), and the load-time
//! edit that dm_control applies to the quadruped model.

use mujoco_rs::prelude::MjModel;
use mujoco_rs::wrappers::mj_auxiliary::MjVfs;

use super::TaskError;

macro_rules! asset {
    ($rel:literal) => {
        (
            $rel,
            include_str!(concat!(env!("LMBOPE_ASSETS_DIR"), "/", $rel)),
        )
    };
}

/// Every embedded file as (path relative to `deps/assets`, contents).
const FILES: &[(&str, &str)] = &[
    asset!("gymnasium/hopper.xml"),
    asset!("gymnasium/half_cheetah.xml"),
    asset!("gymnasium/walker2d_v5.xml"),
    asset!("dm_control/humanoid.xml"),
    asset!("dm_control/quadruped.xml"),
    asset!("dm_control/common/materials.xml"),
    asset!("dm_control/common/skybox.xml"),
    asset!("dm_control/common/visual.xml"),
];

/// Returns the embedded text of `rel` (a path relative to `deps/assets`).
pub(crate) fn text(rel: &str) -> Result<&'static str, TaskError> {
    FILES
        .iter()
        .find(|(p, _)| *p == rel)
        .map(|(_, t)| *t)
        .ok_or_else(|| TaskError::Model(format!("no embedded model file {rel}")))
}

/// Compiles a model whose main file is `rel`, optionally replacing the main file's text by
/// `main_text` (for edited models). Files it includes are served from the same embedded folder,
/// through MuJoCo's virtual file system, so nothing is read from disk at run time.
pub(crate) fn compile(rel: &str, main_text: Option<&str>) -> Result<MjModel, TaskError> {
    quiet_log_file();
    let (dir, main_name) = rel.rsplit_once('/').unwrap_or(("", rel));
    let mut vfs = MjVfs::new();
    for (path, contents) in FILES {
        let Some(inner) = path.strip_prefix(dir).and_then(|p| p.strip_prefix('/')) else {
            continue;
        };
        let contents = if inner == main_name {
            main_text.unwrap_or(contents)
        } else {
            contents
        };
        vfs.add_from_buffer(inner, contents.as_bytes())
            .map_err(|e| TaskError::Model(format!("adding {inner} to MuJoCo's VFS: {e}")))?;
    }
    MjModel::from_xml_vfs(main_name, &vfs)
        .map_err(|e| TaskError::Model(format!("compiling {rel}: {e}")))
}

/// MuJoCo writes warnings to `MUJOCO_LOG.TXT` in the working directory by default; keep them
/// on the console only. The setting is process-wide in MuJoCo, so it is made once, before the
/// first model is compiled.
fn quiet_log_file() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let config = mujoco_rs::prelude::log_config().with_logto_file(false);
        // SAFETY: runs once, before this process compiles its first model; MuJoCo reads the
        // configuration only when it logs.
        unsafe { mujoco_rs::prelude::set_log_config(config) };
    });
}

/// dm_control's `quadruped.make_model(floor_size, terrain=False, rangefinders=False,
/// walls_and_ball=False)`: sets the floor's size, removes the walls, the ball, the target site,
/// the terrain geom and every rangefinder sensor. Edits are made on the source text (byte ranges
/// found by an XML parser) so that everything else stays as dm_control ships it.
pub(crate) fn quadruped_xml(floor_size: f64) -> Result<String, TaskError> {
    let src = text("dm_control/quadruped.xml")?;
    let doc = roxmltree::Document::parse(src)
        .map_err(|e| TaskError::Model(format!("parsing quadruped.xml: {e}")))?;
    let named = |tag: &str, name: &str| {
        doc.descendants()
            .find(|n| n.has_tag_name(tag) && n.attribute("name") == Some(name))
            .ok_or_else(|| {
                TaskError::Model(format!("quadruped.xml has no <{tag} name=\"{name}\">"))
            })
    };
    // (start, end, replacement) edits on the source text.
    let mut edits: Vec<(usize, usize, String)> = Vec::new();
    let floor = named("geom", "floor")?;
    let size = floor
        .attribute_node("size")
        .ok_or_else(|| TaskError::Model("quadruped.xml: floor geom has no size".into()))?;
    let r = size.range_value();
    edits.push((r.start, r.end, format!("{floor_size} {floor_size} .5")));
    for wall in ["wall_px", "wall_py", "wall_nx", "wall_ny"] {
        let r = named("geom", wall)?.range();
        edits.push((r.start, r.end, String::new()));
    }
    for (tag, name) in [("body", "ball"), ("site", "target"), ("geom", "terrain")] {
        let r = named(tag, name)?.range();
        edits.push((r.start, r.end, String::new()));
    }
    for rf in doc.descendants().filter(|n| n.has_tag_name("rangefinder")) {
        let r = rf.range();
        edits.push((r.start, r.end, String::new()));
    }
    edits.sort_by_key(|e| e.0);
    let mut out = String::with_capacity(src.len());
    let mut at = 0;
    for (start, end, with) in edits {
        if start < at {
            return Err(TaskError::Model("quadruped.xml: overlapping edits".into()));
        }
        out.push_str(&src[at..start]);
        out.push_str(&with);
        at = end;
    }
    out.push_str(&src[at..]);
    Ok(out)
}
