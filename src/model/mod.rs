//! The plant: the arm's dynamics, the platform's kinematics and the manipulator's geometry
//! (chapter §3).

pub mod arm;
pub mod kinematics;
pub mod platform;
pub mod trajectory;

pub use arm::{ArmDynamics, ArmParams, ArmState};
pub use platform::{PlatformParams, PlatformState, WheelSpeeds};
pub use trajectory::{Motion, Trajectory};
