//! The limits the core enforces, in one table ([`ALL`]): the size limits, defined here, and the
//! magnitude limits, defined beside the checks whose reasons they explain. The Python bindings
//! export the table as `oasmc_gym._core.LIMITS`, and the Python layer reads its bounds from
//! there (it checks them first only to word a message about a Python value, e.g. an int too
//! large for 64 bits).

/// Most physics steps per control period.
pub const MAX_SUBSTEPS: u32 = 100_000;
/// Most sub-envs of one batch.
pub const MAX_NUM_ENVS: usize = 1 << 20;
/// Most worker threads of one batch.
pub const MAX_THREADS: usize = 1024;
/// The largest step count of a horizon or time limit: 10¹⁵ < 2⁵³, so step counts and times
/// `k·dt` stay exact in `f64`.
pub const MAX_STEPS: u64 = 1_000_000_000_000_000;
/// Most adaptive states (envs) of one controller.
pub const MAX_CONTROLLER_ENVS: usize = 10_000_000;
/// Most steps of one rollout (its trajectory is held in memory).
pub const MAX_ROLLOUT_STEPS: usize = 10_000_000;

/// A limit's value: a count (an int in Python) or a magnitude (a float).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Limit {
    /// A largest count (steps, envs, threads).
    Count(u64),
    /// A magnitude bound (largest, or for `DT_MIN` smallest).
    Magnitude(f64),
}

/// Every limit by name, as the bindings export them.
pub const ALL: [(&str, Limit); 13] = [
    ("MAX_SUBSTEPS", Limit::Count(MAX_SUBSTEPS as u64)),
    ("MAX_NUM_ENVS", Limit::Count(MAX_NUM_ENVS as u64)),
    ("MAX_THREADS", Limit::Count(MAX_THREADS as u64)),
    ("MAX_STEPS", Limit::Count(MAX_STEPS)),
    ("MAX_CONTROLLER_ENVS", Limit::Count(MAX_CONTROLLER_ENVS as u64)),
    ("MAX_ROLLOUT_STEPS", Limit::Count(MAX_ROLLOUT_STEPS as u64)),
    ("DT_MIN", Limit::Magnitude(crate::episode::DT_MIN)),
    ("DT_MAX", Limit::Magnitude(crate::episode::DT_MAX)),
    ("MAX_INPUT", Limit::Magnitude(crate::episode::MAX_INPUT)),
    ("MAX_WEIGHT", Limit::Magnitude(crate::episode::MAX_WEIGHT)),
    ("MAX_OBS_HIGH", Limit::Magnitude(crate::episode::MAX_OBS_HIGH)),
    ("MAX_REFERENCE", Limit::Magnitude(crate::reference::MAX_REFERENCE)),
    (
        "MAX_DISTURBANCE",
        Limit::Magnitude(crate::disturbance::MAX_DISTURBANCE),
    ),
];
