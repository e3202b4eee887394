//! Many copies of one task stepped in parallel (for evaluation and data generation).

use rayon::prelude::*;

use super::{MujocoTask, Step, Task, TaskError, TaskSpec};

/// `n` independent copies of a task, stepped together on a thread pool of its own.
pub struct VecTask {
    tasks: Vec<MujocoTask>,
    pool: rayon::ThreadPool,
}

impl VecTask {
    /// `copies` copies of task `name`, stepped on `threads` threads (0: one per core).
    pub fn new(name: &str, copies: usize, threads: usize) -> Result<Self, TaskError> {
        let first = MujocoTask::new(name)?;
        let mut tasks = Vec::with_capacity(copies);
        for _ in 1..copies {
            tasks.push(first.try_clone()?);
        }
        tasks.insert(0, first);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| TaskError::Model(format!("thread pool: {e}")))?;
        Ok(Self { tasks, pool })
    }

    /// The task's spec.
    pub fn spec(&self) -> &TaskSpec {
        self.tasks[0].spec()
    }

    /// Number of copies.
    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    /// True when there are no copies.
    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }

    /// One copy, for resets or state reads.
    pub fn get_mut(&mut self, i: usize) -> &mut MujocoTask {
        &mut self.tasks[i]
    }

    /// Resets copy `i` with seed `seeds[i]`, in parallel; returns the first observations.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<Vec<Vec<f64>>, TaskError> {
        assert_eq!(seeds.len(), self.tasks.len(), "one seed per copy");
        let tasks = &mut self.tasks;
        // One copy steps on the calling thread: handing it to the pool and back costs more
        // than the step, and the pool's idle threads would spin beside the caller's work.
        if let [task] = tasks.as_mut_slice() {
            return task.reset(seeds[0]).map(|o| vec![o]);
        }
        self.pool.install(|| {
            tasks
                .par_iter_mut()
                .zip(seeds)
                .map(|(t, &s)| t.reset(s))
                .collect()
        })
    }

    /// Steps copy `i` with `actions[i]`, in parallel. Copies whose episode is over are not
    /// stepped and report the error [`TaskError::EpisodeOver`]; reset them first.
    pub fn step(&mut self, actions: &[Vec<f64>]) -> Vec<Result<Step, TaskError>> {
        assert_eq!(actions.len(), self.tasks.len(), "one action per copy");
        let tasks = &mut self.tasks;
        if let [task] = tasks.as_mut_slice() {
            return vec![task.step(&actions[0])];
        }
        self.pool.install(|| {
            tasks
                .par_iter_mut()
                .zip(actions)
                .map(|(t, a)| t.step(a))
                .collect()
        })
    }
}
