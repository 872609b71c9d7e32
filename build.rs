//! Compiles `schemas/` with prost-build fed by protox (pure Rust: no `protoc` on the machine),
//! and writes a FileDescriptorSet (imports included) per kind of recording, for the MCAP
//! schema records: simulation recordings, evolution recordings and comparison views each embed only their own
//! file.

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=schemas");
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    for (file, set) in [
        ("mm/v1/recording.proto", "mm_v1_descriptor_set.bin"),
        ("mm/v1/evolution.proto", "mm_v1_evolution_descriptor_set.bin"),
        ("mm/v1/comparison.proto", "mm_v1_comparison_descriptor_set.bin"),
    ] {
        let fds = protox::compile([file], ["schemas"])?;
        std::fs::write(out_dir.join(set), fds.encode_to_vec())?;
    }
    let all = protox::compile(
        [
            "mm/v1/recording.proto",
            "mm/v1/evolution.proto",
            "mm/v1/comparison.proto",
        ],
        ["schemas"],
    )?;
    prost_build::Config::new().compile_fds(all)?;
    Ok(())
}
