//! The controllers of chapter §4–6. Each is a value with explicit state and a pure
//! `step(&mut self, &Input) -> Output` (ARCHITECTURE.md, "Determinism"): nothing it reads comes from elsewhere,
//! so replay can rebuild it from recorded inputs.

pub mod network;
pub mod pid;
pub mod platform;
pub(crate) mod precompensator;

pub use network::{Network, NetworkConfig, NetworkForm, NetworkInput, NetworkOutput, NetworkUpdate};
pub use pid::{AntiWindup, Pid, PidConfig, PidGains, PidInput, PidOutput};
pub use platform::{
    PlatformControlInput, PlatformControlOutput, PlatformController, PlatformControllerConfig,
    PlatformMapping,
};
pub use precompensator::{Precompensator, PrecompensatorConfig, PrecompensatorInput, PrecompensatorOutput};
