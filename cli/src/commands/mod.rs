//! One module per top-level command.
pub mod bench;
pub mod config_reference;
pub mod data;
pub mod demo;
pub mod eval;
pub mod experiment;
pub mod model_contest;
pub mod model_report;
pub mod results;
pub mod swap;
pub mod sweep;
pub mod task;
pub mod train;
pub mod view;
