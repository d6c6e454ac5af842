//! `pignav run` and `pignav demo`.
use anyhow::Result;
use std::path::Path;

#[derive(clap::Args, Debug)]
pub struct RunArgs {}

pub fn run(_args: &RunArgs, _quiet: bool) -> Result<()> {
    anyhow::bail!("not wired yet")
}

pub fn demo(_scenario: &str, _seed: u64, _keep: Option<&Path>, _quiet: bool) -> Result<()> {
    anyhow::bail!("not wired yet")
}
