//! Rerun recordings (`.rrd` files) of what lmbope computes: the planner's per-step reports,
//! episode scores, PCA maps of visited states, and each experiment's figure and table. Files
//! only: no viewer, no network. The recording streams while it is written, to `NAME.partial`,
//! and is renamed to `NAME` by [`Recorder::finish`]; a killed run leaves a readable `.partial`.
//!
//! Entity paths (timelines in brackets):
//!
//! | path | archetype | what |
//! |---|---|---|
//! | `cells/<cell>/bandit/p_t/episode_<i>` | Scalars [step] | fraction of rollouts that followed BC |
//! | `cells/<cell>/bandit/p_bc_ge/<arm>/episode_<i>` | Scalars [step] | P(x_b >= x_c) per extrinsic arm |
//! | `cells/<cell>/arm_return/<arm>/episode_<i>` | Scalars [step] | mean rollout return per arm (`bc`, `extrinsic_<k>`) |
//! | `cells/<cell>/ess/episode_<i>` | Scalars [step] | effective sample size of the MPPI weights |
//! | `cells/<cell>/reward/episode_<i>`, `cells/<cell>/return/episode_<i>` | Scalars [step] | reward, running episode return |
//! | `cells/<cell>/scores/return`, `.../normalized_score` | Scalars [episode] | per episode |
//! | `cells/<cell>/training/<stage>/{train,validation}` | Scalars [train_<stage>] | loss per epoch (FQE: per logged gradient step), streamed while the stage trains |
//! | `cells/<cell>/note` | TextDocument (static, markdown) | a cell kept without its recording: what its tab shows and where it came from |
//! | `cells/<cell>/{bandit/p_t,ess,arm_return/<arm>}/{mean,upper,lower}` | Scalars [step] | such a cell: mean +- spread over its episodes, from its result |
//! | `cells/<cell>/pca/latent`, `cells/<cell>/pca/observation` | Points2D (static) | visited states, red where the extrinsic arm's rollouts had the higher mean return |
//! | `cells/<cell>/pca/{latent,observation}/now/episode_<i>` | Points2D [step] | the episode's state at the step, over the faint map |
//! | `cells/<cell>/robot` | ViewCoordinates (static) | MuJoCo's frame: right-handed, z up |
//! | `cells/<cell>/robot/world/<geom>` | Capsules3D, Boxes3D, ... and Transform3D (static) | the world's geoms (the floor) |
//! | `cells/<cell>/robot/episode_<i>` | Transform3D (static) | the episode's lane, y = 1.5 m x i |
//! | `cells/<cell>/robot/episode_<i>/<geom>` | Capsules3D, Cylinders3D, Ellipsoids3D or Boxes3D (static), Transform3D [step] | each body geom of the robot, posed at every step |
//! | `figures/<figure>/<series>/{mean,upper,lower}` | Scalars [swept value] | score against the swept value (on a sequence timeline named after the swept key), mean +- spread over seeds |
//! | `figures/<figure>/heatmap` | Boxes2D (static) | one labelled cell per (row, column) |
//! | `tables/<name>` | TextDocument (static, markdown) | result tables (Table I) |
//!
//! The signal comes before the episode in each path because a view's contents can only name
//! a subtree (`path/**`; the viewer supports no other wildcard): each view of a cell shows one
//! signal of every episode, one line per episode.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use lmbope::eval::pca::Pca;
use lmbope::eval::trained::EvalObserver;
use lmbope::eval::{EpisodeResult, StepInfo};
use lmbope::experiment::step_stats::{Moments, StepStats};
use lmbope::planner::StepReport;
use lmbope::task::scene::{Geom, GeomPoses, GeomShape, Scene};
use rerun::RecordingStream;

mod sink;
pub use sink::RecordingWriter;

/// Errors of recordings.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// The SDK refused.
    #[error("{file}: {detail}")]
    Rerun {
        /// The recording file.
        file: String,
        /// What failed.
        detail: String,
    },
}

/// The extrinsic arms' colour, in the PCA maps and a kept cell's bands.
const EXTRINSIC_RED: [u8; 3] = [220, 40, 40];
/// The BC arm's colour (and the other planner signals' in a kept cell's bands).
const BC_BLUE: [u8; 3] = [40, 90, 220];

/// Red where the extrinsic arm's rollouts had the higher mean return at a state, blue where
/// the BC arm's did (or only BC was followed).
fn state_color(extrinsic_better: bool) -> rerun::Color {
    let [r, g, b] = if extrinsic_better {
        EXTRINSIC_RED
    } else {
        BC_BLUE
    };
    rerun::Color::from_rgb(r, g, b)
}

/// How a figure under `figures/<name>` is drawn.
#[derive(Debug, Clone, PartialEq)]
pub enum FigureView {
    /// Score lines plotted against the sequence timeline `timeline`, which holds the swept
    /// value ([`Recorder::log_series`]); the viewer opens on that timeline.
    Plot {
        /// The timeline's name.
        timeline: String,
    },
    /// Labelled 2D boxes ([`Recorder::log_heatmap`]).
    Map,
}

/// What the layout of a recording shows first.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Figure views (entity subtrees under `figures/`), shown first.
    pub figures: Vec<(String, FigureView)>,
    /// Tables (under `tables/`).
    pub tables: Vec<String>,
    /// One tab per cell, in this order.
    pub cells: Vec<CellTab>,
    /// Summary views, (title, entity origin), in one tab: the per-step mean and spread of
    /// planner signals over episodes and seeds, overlaid across groups or experiments.
    pub summaries: Vec<(String, String)>,
    /// The timeline the viewer opens on (the time panel is one per recording): None for the
    /// first plotted figure's, else the viewer's own choice.
    pub timeline: Option<String>,
}

/// A cell's tab: what its entities under `cells/<id>` hold decides its views.
#[derive(Debug, Clone, PartialEq)]
pub enum CellTab {
    /// Logged while the cell ran ([`Recorder::log_step`] and the rest): per-episode planner
    /// traces, training losses and PCA maps.
    Recorded(String),
    /// Drawn from a finished result kept without its recording ([`Recorder::log_kept_cell`]):
    /// a note (with the per-episode scores) and, for a planner, per-step bands over episodes.
    Kept {
        /// The cell's id.
        id: String,
        /// Whether the result holds the planner's per-step signals (a BC cell's has none).
        planner: bool,
    },
}

/// States of one cell kept for its PCA maps.
#[derive(Default)]
struct Visited {
    latent: Vec<f32>,
    latent_dim: usize,
    obs: Vec<f32>,
    obs_dim: usize,
    extrinsic_better: Vec<bool>,
    /// Each visited state's (episode, step), for the maps' marker of the current state.
    at: Vec<(usize, usize)>,
}

/// How long a flush may wait for the SDK's batcher: the sink itself never waits (a failed
/// write is kept and reported by [`Recorder::finish`]), so this bounds the rest.
const FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(60);

/// A recording being written.
pub struct Recorder {
    rec: RecordingStream,
    sink: sink::SinkHandle,
    path: PathBuf,
    partial: PathBuf,
    visited: Mutex<HashMap<String, Visited>>,
    /// Series already given a legend name (each once, as a static `SeriesLines`).
    named: Mutex<std::collections::HashSet<String>>,
    /// Each cell's robot, to draw at every step's poses.
    scenes: Mutex<HashMap<String, std::sync::Arc<Scene>>>,
    /// Cells whose world geoms (the floor) are drawn.
    world_drawn: Mutex<std::collections::HashSet<String>>,
}

fn blueprint(layout: &Layout) -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{
        Blueprint, ContainerLike, Grid, Spatial2DView, Spatial3DView, Tabs, TextDocumentView,
        TimeSeriesView,
    };
    let mut tabs: Vec<ContainerLike> = Vec::new();
    let mut first: Vec<ContainerLike> = layout
        .figures
        .iter()
        .map(|(f, view)| match view {
            FigureView::Plot { .. } => ContainerLike::from(
                TimeSeriesView::new(f)
                    .with_origin(format!("figures/{f}"))
                    .with_contents(["$origin/**"]),
            ),
            FigureView::Map => ContainerLike::from(
                Spatial2DView::new(f)
                    .with_origin(format!("figures/{f}"))
                    .with_contents(["$origin/**"]),
            ),
        })
        .collect();
    first.extend(
        layout.tables.iter().map(|t| {
            ContainerLike::from(TextDocumentView::new(t).with_origin(format!("tables/{t}")))
        }),
    );
    if !first.is_empty() {
        tabs.push(Grid::new(first).with_name("results").into());
    }
    if !layout.summaries.is_empty() {
        let views: Vec<ContainerLike> = layout
            .summaries
            .iter()
            .map(|(title, origin)| {
                ContainerLike::from(
                    TimeSeriesView::new(title.as_str())
                        .with_origin(origin.as_str())
                        .with_contents(["$origin/**"]),
                )
            })
            .collect();
        tabs.push(
            Grid::new(views)
                .with_name("mean ± spread over episodes and seeds")
                .into(),
        );
    }
    for tab in &layout.cells {
        let c = match tab {
            CellTab::Recorded(c) | CellTab::Kept { id: c, .. } => c,
        };
        let series = |title: &str, sub: &str| {
            ContainerLike::from(
                TimeSeriesView::new(title)
                    .with_origin(format!("cells/{c}/{sub}"))
                    .with_contents(["$origin/**"]),
            )
        };
        let map = |title: &str, sub: &str| {
            ContainerLike::from(
                Spatial2DView::new(title)
                    .with_origin(format!("cells/{c}/{sub}"))
                    .with_contents(["$origin/**"]),
            )
        };
        let views = match tab {
            CellTab::Recorded(_) => vec![
                ContainerLike::from(
                    Spatial3DView::new("the robot at the step (episode i in lane y = i)")
                        .with_origin(format!("cells/{c}/robot"))
                        .with_contents(["$origin/**"]),
                ),
                series("p_t and P(x_b >= x_c)", "bandit"),
                series("mean rollout return per arm", "arm_return"),
                series("episode return", "return"),
                series("reward", "reward"),
                series("MPPI effective sample size", "ess"),
                series("training losses (timeline train_<stage>)", "training"),
                // The titles carry the colours' key: a 2D view has no legend of its own.
                map(
                    "PCA of latent states (red: the extrinsic arm returned more; blue: BC)",
                    "pca/latent",
                ),
                map(
                    "PCA of observations (red: the extrinsic arm returned more; blue: BC)",
                    "pca/observation",
                ),
            ],
            CellTab::Kept { planner, .. } => {
                let mut v = vec![ContainerLike::from(
                    TextDocumentView::new("kept without its recording")
                        .with_origin(format!("cells/{c}/note")),
                )];
                if *planner {
                    v.extend([
                        series("p_t, mean ± spread over episodes", "bandit"),
                        series("mean rollout return per arm, over episodes", "arm_return"),
                        series("MPPI effective sample size, over episodes", "ess"),
                    ]);
                }
                v
            }
        };
        tabs.push(Grid::new(views).with_name(c.as_str()).into());
    }
    let bp = Blueprint::new(Tabs::new(tabs)).with_auto_views(false);
    let figure_timeline = layout.figures.iter().find_map(|(_, v)| match v {
        FigureView::Plot { timeline } => Some(timeline),
        FigureView::Map => None,
    });
    match layout.timeline.as_ref().or(figure_timeline) {
        Some(t) => bp.with_time_panel(rerun::blueprint::TimePanel::new().with_timeline(t)),
        None => bp,
    }
}

impl Recorder {
    /// Starts a recording at `path` (streamed to `path` + `.partial` until [`Self::finish`]).
    pub fn create(path: &Path, app: &str, layout: &Layout) -> Result<Self, VizError> {
        let partial = PathBuf::from(format!("{}.partial", path.display()));
        if let Some(d) = path.parent() {
            std::fs::create_dir_all(d).map_err(|e| err(path, e))?;
        }
        let file = std::fs::File::create(&partial).map_err(|e| err(&partial, e))?;
        Self::create_with_writer(path, app, layout, Box::new(file))
    }

    /// [`Self::create`] with the stream's bytes going to `writer` in place of the `.partial`
    /// file (which [`Self::finish`] still renames): how a test injects a failing disk.
    pub fn create_with_writer(
        path: &Path,
        app: &str,
        layout: &Layout,
        writer: RecordingWriter,
    ) -> Result<Self, VizError> {
        let partial = PathBuf::from(format!("{}.partial", path.display()));
        // Chunks of up to 2 s of rows (the SDK's default is 0.2 s): fewer, longer chunks for
        // runs whose planner logs ~10 scalars every ~10 ms (the demo's files came out the same
        // size either way). Episodes end with a flush, so a killed run loses at most 2 s.
        let batching = rerun::log::ChunkBatcherConfig {
            flush_tick: std::time::Duration::from_secs(2),
            ..rerun::log::ChunkBatcherConfig::DEFAULT
        };
        let (file_sink, handle) = sink::checked_sink(writer).map_err(|e| err(&partial, e))?;
        let sinks: Vec<Box<dyn rerun::sink::LogSink>> = vec![Box::new(file_sink)];
        let rec = rerun::RecordingStreamBuilder::new(rerun::ApplicationId::new_or_unknown(app))
            .batcher_config(batching)
            .with_blueprint(blueprint(layout))
            .set_sinks(sinks)
            .map_err(|e| err(path, e))?;
        Ok(Self {
            rec,
            sink: handle,
            path: path.to_path_buf(),
            partial,
            visited: Mutex::new(HashMap::new()),
            named: Mutex::new(std::collections::HashSet::new()),
            scenes: Mutex::new(HashMap::new()),
            world_drawn: Mutex::new(std::collections::HashSet::new()),
        })
    }

    /// The first write of this recording that failed, if one did (the file named).
    pub fn write_error(&self) -> Option<VizError> {
        self.sink.error().map(|e| err(&self.partial, e))
    }

    /// Flushes what was logged so far into the file, within [`FLUSH_TIMEOUT`]; Err for a
    /// write that failed, now or earlier.
    fn flush(&self) -> Result<(), VizError> {
        self.rec
            .flush_with_timeout(FLUSH_TIMEOUT)
            .map_err(|e| err(&self.partial, e))?;
        match self.write_error() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn log(&self, entity: String, a: &impl rerun::AsComponents) {
        // A failing log call cannot be reported from inside an evaluation; the SDK logs it,
        // and `finish` reports the sink's state.
        let _ = self.rec.log(entity, a);
    }

    fn scalar(&self, entity: String, v: f64) {
        if v.is_finite() {
            self.log(entity, &rerun::Scalars::single(v));
        }
    }

    /// A scalar on a series whose legend says what it is (`P(x_b >= x_c), extrinsic 0,
    /// episode 3`) rather than the last parts of its entity path; the name is logged once.
    fn named_scalar(&self, entity: String, v: f64, name: impl FnOnce() -> String) {
        let first = self
            .named
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(entity.clone());
        if first {
            let _ = self.rec.log_static(
                entity.clone(),
                &rerun::SeriesLines::new().with_names([name()]),
            );
        }
        self.scalar(entity, v);
    }

    /// A recording property `name` (shown in the viewer's recording panel, read back by the
    /// SDKs under `/__properties/NAME`): one text field per pair, e.g. a cell's provenance.
    pub fn log_properties(&self, name: &str, fields: &[(&'static str, String)]) {
        let mut v = rerun::AnyValues::default();
        for (k, val) in fields {
            v = v.with_component::<rerun::components::Text>(*k, [val.as_str()]);
        }
        // As with `log`: a failure shows in `finish`.
        let _ = self.rec.send_property(name, &v);
    }

    /// An observer of one cell's evaluation, for [`lmbope::eval::trained::evaluate_run`].
    pub fn cell<'a>(&'a self, cell: &'a str) -> CellObserver<'a> {
        CellObserver { rec: self, cell }
    }

    /// One loss-curve entry of training stage `stage` of `cell`, on the stage's own timeline
    /// `train_<stage>` (epochs; gradient steps for FQE).
    pub fn log_training(&self, cell: &str, stage: &str, step: usize, train: f64, validation: f64) {
        // Only the stage's timeline: this thread may hold other timelines' times.
        self.rec.reset_time();
        let Ok(timeline) = rerun::TimelineName::try_new(format!("train_{stage}")) else {
            return;
        };
        self.rec.set_time_sequence(timeline, step as i64);
        let base = format!("cells/{cell}/training/{stage}");
        self.scalar(format!("{base}/train"), train);
        self.scalar(format!("{base}/validation"), validation);
        self.rec.reset_time();
    }

    /// One step of episode `episode` of `cell`.
    pub fn log_step(
        &self,
        cell: &str,
        episode: usize,
        step: &StepInfo<'_>,
        report: Option<&StepReport>,
    ) {
        if let Some(poses) = step.poses {
            self.log_robot(cell, episode, step.step, poses);
        }
        let (base, ep) = (format!("cells/{cell}"), format!("episode_{episode}"));
        self.rec.set_time_sequence("step", step.step as i64);
        self.scalar(format!("{base}/reward/{ep}"), step.reward);
        self.scalar(format!("{base}/return/{ep}"), step.episode_return);
        let Some(r) = report else {
            return;
        };
        self.named_scalar(format!("{base}/bandit/p_t/{ep}"), r.p_bc, || {
            format!("p_t, episode {episode}")
        });
        self.scalar(format!("{base}/ess/{ep}"), r.effective_sample_size);
        for (k, p) in r.p_bc_ge.iter().enumerate() {
            if let Some(p) = p {
                self.named_scalar(
                    format!("{base}/bandit/p_bc_ge/extrinsic_{k}/{ep}"),
                    *p,
                    || format!("P(x_b >= x_c), extrinsic {k}, episode {episode}"),
                );
            }
        }
        for (k, m) in r.arm_mean_returns.iter().enumerate() {
            if let Some(m) = m {
                let arm = arm_name(k);
                self.named_scalar(format!("{base}/arm_return/{arm}/{ep}"), *m, || {
                    format!("{arm} arm, episode {episode}")
                });
            }
        }
        let better = r
            .arm_mean_returns
            .iter()
            .skip(1)
            .flatten()
            .any(|&m| r.arm_mean_returns[0].is_none_or(|b| m > b));
        let mut v = self.visited.lock().unwrap_or_else(|p| p.into_inner());
        let e = v.entry(cell.to_string()).or_default();
        e.latent_dim = r.latent.len();
        e.latent.extend_from_slice(&r.latent);
        e.obs_dim = step.obs.len();
        e.obs.extend(step.obs.iter().map(|&x| x as f32));
        e.extrinsic_better.push(better);
        e.at.push((episode, step.step));
    }

    /// A finished episode of `cell`.
    pub fn log_episode(&self, cell: &str, episode: usize, r: &EpisodeResult) {
        self.rec.set_time_sequence("episode", episode as i64);
        self.scalar(format!("cells/{cell}/scores/return"), r.episode_return);
        self.scalar(
            format!("cells/{cell}/scores/normalized_score"),
            r.normalized_score,
        );
        // A failed write is kept by the sink and reported by `finish`.
        let _ = self.flush();
    }

    /// A finished cell kept without its recording, from what its result holds: `note`
    /// (markdown) at `cells/<cell>/note`, each episode's scores as [`Self::log_episode`] logs
    /// them, and each planner signal's per-step mean and spread over the episodes as a band
    /// beside where the recording has one line per episode (`cells/<cell>/bandit/p_t/mean`,
    /// `.../ess/mean`, `.../arm_return/<arm>/mean`, with `upper` and `lower`).
    pub fn log_kept_cell(
        &self,
        cell: &str,
        note: &str,
        episodes: &[EpisodeResult],
        stats: Option<&StepStats>,
    ) {
        let _ = self.rec.log_static(
            format!("cells/{cell}/note"),
            &rerun::TextDocument::new(note).with_media_type(rerun::MediaType::markdown()),
        );
        for (i, e) in episodes.iter().enumerate() {
            self.log_episode(cell, i, e);
        }
        self.rec.reset_time();
        for (signal, m) in stats.map(|s| &s.signals).into_iter().flatten() {
            // Signal names are the recording's entity names, except p_t's (under `bandit`).
            let sub = if signal == "p_t" {
                "bandit/p_t"
            } else {
                signal.as_str()
            };
            self.log_step_band(
                &format!("cells/{cell}/{sub}"),
                &format!("{signal} over {} episodes", episodes.len()),
                m,
                if signal.starts_with("arm_return/extrinsic") {
                    EXTRINSIC_RED
                } else {
                    BC_BLUE
                },
            );
        }
    }

    /// PCA maps of the states `cell` visited so far (Fig. 4a/4b); returns the number of states.
    pub fn log_pca(&self, cell: &str) -> usize {
        let v = self.visited.lock().unwrap_or_else(|p| p.into_inner());
        let Some(e) = v.get(cell) else {
            return 0;
        };
        let colors: Vec<rerun::Color> =
            e.extrinsic_better.iter().map(|&b| state_color(b)).collect();
        for (name, rows, d) in [
            ("latent", &e.latent, e.latent_dim),
            ("observation", &e.obs, e.obs_dim),
        ] {
            let pca = Pca::fit(rows, d, 2);
            if pca.components.len() < 2 {
                continue;
            }
            let xy = pca.project(rows, d);
            let points: Vec<(f32, f32)> = xy.chunks(2).map(|p| (p[0], p[1])).collect();
            let _ = self.rec.log_static(
                format!("cells/{cell}/pca/{name}"),
                &rerun::Points2D::new(points.iter().copied())
                    // Faint: the current state's marker goes over them.
                    .with_colors(colors.iter().map(|c| {
                        let [r, g, b, _] = c.to_array();
                        rerun::Color::from_unmultiplied_rgba(r, g, b, 90)
                    }))
                    // Screen-sized points: the two spaces' extents differ by orders of magnitude.
                    .with_radii([rerun::components::Radius::new_ui_points(2.5)]),
            );
            // The state of each episode at the step the timeline is at.
            for (&(episode, step), (p, c)) in e.at.iter().zip(points.iter().zip(&colors)) {
                self.rec.set_time_sequence("step", step as i64);
                let _ = self.rec.log(
                    format!("cells/{cell}/pca/{name}/now/episode_{episode}"),
                    &rerun::Points2D::new([*p])
                        .with_colors([*c])
                        .with_radii([rerun::components::Radius::new_ui_points(7.0)]),
                );
            }
            self.rec.reset_time();
        }
        e.extrinsic_better.len()
    }

    /// A figure's series on the sequence timeline `timeline` (the swept value): `points` are
    /// (x, mean, spread); drawn as the mean line with thin lines at mean +- spread.
    pub fn log_series(
        &self,
        figure: &str,
        timeline: &str,
        series: &str,
        points: &[(i64, f64, f64)],
        color: [u8; 3],
    ) {
        self.log_band(
            &format!("figures/{figure}/{series}"),
            timeline,
            series,
            points,
            color,
        );
    }

    /// A band under `base`: `base/mean` with thin lines `base/upper` and `base/lower` at mean
    /// +- spread, at the points (x, mean, spread) of the sequence timeline `timeline`.
    pub fn log_band(
        &self,
        base: &str,
        timeline: &str,
        series: &str,
        points: &[(i64, f64, f64)],
        color: [u8; 3],
    ) {
        let c = rerun::Color::from_rgb(color[0], color[1], color[2]);
        for (part, width, name) in [
            ("mean", 2.5f32, series.to_string()),
            ("upper", 0.8, format!("{series} + spread")),
            ("lower", 0.8, format!("{series} - spread")),
        ] {
            let _ = self.rec.log_static(
                format!("{base}/{part}"),
                &rerun::SeriesLines::new()
                    .with_colors([c])
                    .with_widths([width])
                    .with_names([name]),
            );
        }
        // An empty name cannot be a timeline; fall back to a fixed one.
        let timeline = rerun::TimelineName::try_new(timeline)
            .unwrap_or_else(|_| rerun::TimelineName::from_static_str("sweep"));
        for &(x, mean, spread) in points {
            self.rec.set_time_sequence(timeline, x);
            self.scalar(format!("{base}/mean"), mean);
            self.scalar(format!("{base}/upper"), mean + spread);
            self.scalar(format!("{base}/lower"), mean - spread);
        }
        // Later logs must not carry the swept value as their time.
        self.rec.reset_time();
    }

    /// A signal's per-step mean and spread ([`Moments::mean_std`]) as a [`Self::log_band`] on
    /// the `step` timeline.
    pub fn log_step_band(&self, base: &str, series: &str, m: &Moments, color: [u8; 3]) {
        let points: Vec<(i64, f64, f64)> = m
            .mean_std()
            .into_iter()
            .map(|(step, mean, sd)| (step as i64, mean, sd))
            .collect();
        self.log_band(base, "step", series, &points, color);
    }

    /// A heatmap: `values[r][c]` drawn as unit boxes labelled with the value (Fig. 3a).
    pub fn log_heatmap(&self, figure: &str, rows: &[String], cols: &[String], values: &[Vec<f64>]) {
        let (mut mins, mut sizes, mut colors, mut labels) = (vec![], vec![], vec![], vec![]);
        for (r, row) in values.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                mins.push((c as f32, r as f32));
                sizes.push((0.95f32, 0.95f32));
                let t = v.clamp(0.0, 1.0);
                colors.push(rerun::Color::from_rgb(
                    (255.0 * t) as u8,
                    60,
                    (255.0 * (1.0 - t)) as u8,
                ));
                labels.push(format!("{} / {}: {v:.2}", rows[r], cols[c]));
            }
        }
        let _ = self.rec.log_static(
            format!("figures/{figure}/heatmap"),
            // Boxes are outlines: thick ones, so that the colour reads.
            &rerun::Boxes2D::from_mins_and_sizes(mins, sizes)
                .with_radii([rerun::components::Radius::new_ui_points(4.0)])
                .with_colors(colors)
                .with_labels(labels),
        );
    }

    /// A markdown table.
    pub fn log_table(&self, name: &str, markdown: &str) {
        let _ = self.rec.log_static(
            format!("tables/{name}"),
            &rerun::TextDocument::new(markdown).with_media_type(rerun::MediaType::markdown()),
        );
    }

    /// Copies the data of the recording at `path` (a cell's) into this one, under the same
    /// entity paths; its blueprint is not copied. Returns the number of messages copied.
    pub fn include(&self, path: &Path) -> Result<usize, VizError> {
        use rerun::log::LogMsg;
        let store = self
            .rec
            .store_info()
            .map(|i| i.store_id)
            .ok_or_else(|| err(&self.path, "the recording is disabled"))?;
        // What this recording logged so far goes first: copied messages bypass the batcher.
        self.flush()?;
        let file = std::fs::File::open(path).map_err(|e| err(path, e))?;
        let mut copied = 0;
        for msg in re_log_encoding::DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
            let msg = msg.map_err(|e| err(path, e))?;
            // A cell's recording properties (its provenance and inputs) stay in the cell's
            // recording: they would pass for the report's own.
            let is_property = |data: &re_chunk::external::re_log_types::ArrowMsg| {
                re_chunk::Chunk::from_arrow_msg(data)
                    .is_ok_and(|c| c.entity_path().to_string().starts_with("/__properties"))
            };
            if let LogMsg::ArrowMsg(id, data) = msg
                && id.kind() == rerun::StoreKind::Recording
                && !is_property(&data)
            {
                self.rec.record_msg(LogMsg::ArrowMsg(store.clone(), data));
                copied += 1;
            }
        }
        Ok(copied)
    }

    /// Flushes, ends the stream (its footer) and renames the file to its final name. A write
    /// that failed anywhere in the recording (a full disk) is the error, naming the `.partial`
    /// file, which then keeps its name: a final name always holds a whole recording.
    pub fn finish(self) -> Result<PathBuf, VizError> {
        let flushed = self.flush();
        let ended = self.sink.finish().map_err(|e| err(&self.partial, e));
        drop(self.rec);
        flushed?;
        ended?;
        std::fs::rename(&self.partial, &self.path).map_err(|e| err(&self.path, e))?;
        Ok(self.path)
    }
}

/// What is wrong with `path` as a finished recording, if anything: it must start with an RRD
/// stream header and end with the stream footer the SDK writes when a recording is finished
/// (a file cut short, or still being written, has none). Reads the header and the footer, not
/// the messages.
pub fn recording_problem(path: &Path) -> Result<Option<String>, VizError> {
    let file = std::fs::File::open(path).map_err(|e| err(path, e))?;
    Ok(
        match futures_executor::block_on(re_log_encoding::read_rrd_footer(&file)) {
            Ok(Some(_)) => None,
            Ok(None) => Some(
                "cut short or still being written: no RRD footer at its end (a finished \
                 recording has one)"
                    .into(),
            ),
            Err(e) => Some(format!("not a whole Rerun recording: {e}")),
        },
    )
}

/// How far a recording reads: its messages, and what stopped the decoder early when the file
/// is truncated or still being written (None: it reads to its end).
pub fn recording_extent(path: &Path) -> Result<(usize, Option<String>), VizError> {
    let file = std::fs::File::open(path).map_err(|e| err(path, e))?;
    let mut n = 0;
    for msg in re_log_encoding::DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        match msg {
            Ok(_) => n += 1,
            Err(e) => return Ok((n, Some(e.to_string()))),
        }
    }
    Ok((n, None))
}

/// The entity name of arm `k`.
pub fn arm_name(k: usize) -> String {
    if k == 0 {
        "bc".into()
    } else {
        format!("extrinsic_{}", k - 1)
    }
}

fn err(p: &Path, e: impl std::fmt::Display) -> VizError {
    VizError::Rerun {
        file: p.display().to_string(),
        detail: e.to_string(),
    }
}

/// Records one cell's evaluation.
pub struct CellObserver<'a> {
    rec: &'a Recorder,
    cell: &'a str,
}

impl EvalObserver for CellObserver<'_> {
    fn wants_poses(&self) -> bool {
        true
    }

    fn on_scene(&self, scene: &Scene) {
        self.rec.log_scene(self.cell, scene);
    }

    fn on_step(&self, episode: usize, step: &StepInfo<'_>, report: Option<&StepReport>) {
        self.rec.log_step(self.cell, episode, step, report);
    }

    fn on_episode(&self, episode: usize, result: &EpisodeResult) {
        self.rec.log_episode(self.cell, episode, result);
    }
}

/// Lateral distance between the lanes the episodes' robots are drawn in, metres: episode `i`
/// walks at y = `i` lanes, so that all of a cell's episodes are seen at once.
const LANE_WIDTH: f32 = 1.5;

/// The largest half size a floor is drawn with, metres.
const FLOOR_HALF_SIZE: f32 = 3.0;

fn geom_color(rgba: [f32; 4]) -> rerun::Color {
    let [r, g, b, a] = rgba.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8);
    rerun::Color::from_unmultiplied_rgba(r, g, b, a)
}

impl Recorder {
    /// The robot of `cell`'s task: its geoms' shapes, drawn by [`Self::log_robot`] at each
    /// step's poses. Logged once per cell, before its episodes.
    pub fn log_scene(&self, cell: &str, scene: &Scene) {
        let _ = self.rec.log_static(
            format!("cells/{cell}/robot"),
            &rerun::ViewCoordinates::RIGHT_HAND_Z_UP(),
        );
        let mut s = self.scenes.lock().unwrap_or_else(|p| p.into_inner());
        s.insert(cell.to_string(), std::sync::Arc::new(scene.clone()));
    }

    /// One geom's shape at `path`, centred on the geom's frame as MuJoCo's are.
    fn log_shape(&self, path: String, g: &Geom) {
        let color = [geom_color(g.rgba)];
        let solid = rerun::components::FillMode::Solid;
        let _ = match g.shape {
            GeomShape::Capsule {
                radius,
                half_length,
            } => self.rec.log_static(
                path,
                &rerun::Capsules3D::from_lengths_and_radii([2.0 * half_length], [radius])
                    // Rerun's capsule starts at the origin; MuJoCo's is centred on it.
                    .with_translations([(0.0, 0.0, -half_length)])
                    .with_colors(color),
            ),
            GeomShape::Cylinder {
                radius,
                half_length,
            } => self.rec.log_static(
                path,
                &rerun::Cylinders3D::from_lengths_and_radii([2.0 * half_length], [radius])
                    .with_colors(color)
                    .with_fill_mode(solid),
            ),
            GeomShape::Sphere { radius } => self.rec.log_static(
                path,
                &rerun::Ellipsoids3D::from_radii([radius])
                    .with_colors(color)
                    .with_fill_mode(solid),
            ),
            GeomShape::Ellipsoid { radii } => self.rec.log_static(
                path,
                &rerun::Ellipsoids3D::from_half_sizes([radii])
                    .with_colors(color)
                    .with_fill_mode(solid),
            ),
            GeomShape::Box { half_sizes } => self.rec.log_static(
                path,
                &rerun::Boxes3D::from_half_sizes([half_sizes])
                    .with_colors(color)
                    .with_fill_mode(solid),
            ),
            // A floor the size of the model's (40 m for gymnasium's) would set the view's
            // framing and leave the robot a dot: drawn at most FLOOR_HALF_SIZE across, faint.
            GeomShape::Plane { half_sizes } => self.rec.log_static(
                path,
                &rerun::Boxes3D::from_half_sizes([(
                    half_sizes[0].min(FLOOR_HALF_SIZE),
                    half_sizes[1].min(FLOOR_HALF_SIZE),
                    0.0,
                )])
                .with_colors([geom_color([g.rgba[0], g.rgba[1], g.rgba[2], 0.4])])
                .with_fill_mode(solid),
            ),
        };
    }

    /// The robot of episode `episode` of `cell` at this step's geom poses (on the step
    /// timeline), in the episode's lane. The world's geoms (the floor) are drawn once, where the
    /// first poses put them.
    pub fn log_robot(&self, cell: &str, episode: usize, step: usize, poses: &GeomPoses) {
        // A clone of the Arc, so that the lock is not held while logging.
        let scene = {
            let scenes = self.scenes.lock().unwrap_or_else(|p| p.into_inner());
            scenes.get(cell).cloned()
        };
        let Some(scene) = scene else {
            return;
        };
        let base = format!("cells/{cell}/robot");
        let lane = format!("{base}/episode_{episode}");
        let placed = scene
            .geoms
            .iter()
            .zip(poses.positions.iter().zip(&poses.rotations));
        if step == 0 {
            let _ = self.rec.log_static(
                lane.clone(),
                &rerun::Transform3D::from_translation((0.0, LANE_WIDTH * episode as f32, 0.0)),
            );
            let first_world = {
                let mut w = self.world_drawn.lock().unwrap_or_else(|p| p.into_inner());
                w.insert(cell.to_string())
            };
            for (g, (p, q)) in placed.clone() {
                if g.fixed && !first_world {
                    continue;
                }
                let path = if g.fixed {
                    format!("{base}/world/{}", g.name)
                } else {
                    format!("{lane}/{}", g.name)
                };
                self.log_shape(path.clone(), g);
                if g.fixed {
                    let _ = self.rec.log_static(
                        path,
                        &rerun::Transform3D::from_translation_rotation(
                            *p,
                            rerun::Quaternion::from_xyzw(*q),
                        ),
                    );
                }
            }
        }
        self.rec.set_time_sequence("step", step as i64);
        for (g, (p, q)) in placed.filter(|(g, _)| !g.fixed) {
            let _ = self.rec.log(
                format!("{lane}/{}", g.name),
                &rerun::Transform3D::from_translation_rotation(
                    *p,
                    rerun::Quaternion::from_xyzw(*q),
                ),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disk with `room` bytes left.
    struct Disk {
        room: usize,
    }

    impl std::io::Write for Disk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if buf.len() > self.room {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::StorageFull,
                    "No space left on device",
                ));
            }
            self.room -= buf.len();
            Ok(buf.len())
        }

        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn layout() -> Layout {
        Layout {
            figures: Vec::new(),
            tables: Vec::new(),
            cells: Vec::new(),
            summaries: Vec::new(),
            timeline: None,
        }
    }

    fn log_steps(rec: &Recorder, steps: i64) {
        for i in 0..steps {
            rec.rec.set_time_sequence("step", i);
            rec.scalar("cells/c/reward/episode_0".into(), (i as f64).sin());
        }
    }

    #[test]
    fn a_full_disk_fails_the_recording_by_name_without_a_hang_or_a_rename() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("recording.rrd");
        let rec = Recorder::create_with_writer(&path, "t", &layout(), Box::new(Disk { room: 600 }))
            .expect("created");
        log_steps(&rec, 2000);
        let started = std::time::Instant::now();
        // Flushes along the way return; the failed write is kept.
        assert!(rec.flush().is_err());
        assert!(rec.write_error().is_some());
        let e = rec.finish().expect_err("the disk is full").to_string();
        assert!(
            e.contains("recording.rrd.partial") && e.contains("No space left on device"),
            "{e}"
        );
        assert!(
            !path.exists(),
            "a final name always holds a whole recording"
        );
        assert!(started.elapsed() < std::time::Duration::from_secs(30));
    }

    /// The chunks of the recording at `path` as text: (entity path, the chunk printed).
    fn chunks(path: &Path) -> Vec<(String, String)> {
        use rerun::log::LogMsg;
        let file = std::fs::File::open(path).expect("recording");
        re_log_encoding::DecoderApp::decode_lazy(std::io::BufReader::new(file))
            .filter_map(|m| match m.expect("decodes") {
                LogMsg::ArrowMsg(_, data) => {
                    let c = re_chunk::Chunk::from_arrow_msg(&data).expect("a chunk");
                    Some((c.entity_path().to_string(), format!("{c}")))
                }
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_planner_series_is_named_once_for_its_legend() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("recording.rrd");
        let rec = Recorder::create(&path, "t", &layout()).expect("created");
        let entity = "cells/c/bandit/p_bc_ge/extrinsic_0/episode_3";
        for i in 0..3 {
            rec.rec.set_time_sequence("step", i);
            rec.named_scalar(entity.into(), 0.5, || {
                "P(x_b >= x_c), extrinsic 0, episode 3".into()
            });
        }
        rec.finish().expect("finished");
        let named: Vec<_> = chunks(&path)
            .into_iter()
            .filter(|(e, text)| {
                e == &format!("/{entity}") && text.contains("P(x_b >= x_c), extrinsic 0, episode 3")
            })
            .collect();
        assert_eq!(named.len(), 1, "{:?}", chunks(&path));
    }

    #[test]
    fn a_recording_with_room_is_whole_under_its_final_name() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("recording.rrd");
        let rec = Recorder::create(&path, "t", &layout()).expect("created");
        log_steps(&rec, 2000);
        let done = rec.finish().expect("finished");
        assert_eq!(done, path);
        assert_eq!(recording_problem(&path).expect("read"), None);
        assert!(!dir.path().join("recording.rrd.partial").exists());
    }
}
