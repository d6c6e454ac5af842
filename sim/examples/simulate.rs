//! `cargo run -p pignav-sim --release --example simulate -- SCENARIO OUT [SEED]`
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        return Err("usage: simulate SCENARIO OUT [SEED]".into());
    }
    let seed = args.get(3).map_or(Ok(1), |s| s.parse())?;
    let sc = pignav_sim::load_scenario(&args[1])?;
    let t = std::time::Instant::now();
    let summary = pignav_sim::simulate(&sc, seed, std::path::Path::new(&args[2]))?;
    println!("{summary} ({:.1} s wall)", t.elapsed().as_secs_f64());
    Ok(())
}
