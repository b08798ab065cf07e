//! The lab: the paper's experiments ([`eval`]), the benchmarks ([`bench`]), the baselines the
//! Switcher is compared with ([`baseline`]), and the DS-window datasets ([`ds_windows`]).
//! Research code: the `seeswitch` binary runs it (`eval`, `bench`, `ds-windows`); the service
//! (`seeswitch-server`) never links it.

pub mod baseline;
pub mod bench;
mod by_input;
pub mod ds_windows;
pub mod eval;
mod host;

pub use host::Host;
