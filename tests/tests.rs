//! Integration tests: parity of the tasks with gymnasium and dm_control, and the commands.
//! One test binary (ripgrep's layout); helpers in `util`.

mod cli_task;
mod data;
mod experiment;
mod generate;
mod parity;
mod results;
mod train;
mod util;
mod view;
