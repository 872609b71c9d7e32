//! What the benchmarks share: the floor a reader of mm files pays.

use mm::record::names;
use prost::Message;

/// `mcap::MessageStream` plus a protobuf decode of every mm.v1 message of a recording: the
/// cost of a bare read, that verification and export are measured against.
pub fn bare_read(bytes: &[u8]) -> usize {
    let mut decoded = 0;
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        let d = &m.data[..];
        let ok = match m.channel.topic.as_str() {
            names::PRECOMPENSATOR_INPUT => mm::wire::PrecompensatorInput::decode(d).is_ok(),
            names::PRECOMPENSATOR_OUTPUT => mm::wire::PrecompensatorOutput::decode(d).is_ok(),
            names::PID_INPUT => mm::wire::PidInput::decode(d).is_ok(),
            names::PID_OUTPUT => mm::wire::PidOutput::decode(d).is_ok(),
            names::NETWORK_INPUT => mm::wire::NetworkInput::decode(d).is_ok(),
            names::NETWORK_OUTPUT => mm::wire::NetworkOutput::decode(d).is_ok(),
            names::PLATFORM_INPUT => mm::wire::PlatformControlInput::decode(d).is_ok(),
            names::PLATFORM_OUTPUT => mm::wire::PlatformControlOutput::decode(d).is_ok(),
            names::PLANT => mm::wire::PlantState::decode(d).is_ok(),
            names::SNAPSHOT => mm::wire::Snapshot::decode(d).is_ok(),
            _ => true,
        };
        decoded += ok as usize;
    }
    decoded
}
