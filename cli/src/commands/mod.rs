//! One module per top-level command.
pub mod bench;
pub mod data;
pub mod demo;
pub mod task;
