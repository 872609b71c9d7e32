//! Compiles `schemas/` with prost-build fed by protox (pure Rust: no `protoc` on the machine),
//! and writes the FileDescriptorSet (imports included) that MCAP schema records embed.

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let files = ["mm/v1/recording.proto"];
    println!("cargo:rerun-if-changed=schemas");
    let fds = protox::compile(files, ["schemas"])?;
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("mm_v1_descriptor_set.bin"), fds.encode_to_vec())?;
    prost_build::Config::new().compile_fds(fds)?;
    Ok(())
}
