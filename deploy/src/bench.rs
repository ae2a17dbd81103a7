//! `bpa bench` (filled in below).
#[derive(clap::Args)]
pub struct BenchArgs {}
pub fn main(_a: &BenchArgs) -> anyhow::Result<()> {
    Ok(())
}
