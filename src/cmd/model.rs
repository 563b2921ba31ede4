//! `proood model info`: parameters and FLOPs per frame of each part of a model size, laid out
//! like the paper's efficiency table.

use anyhow::Result;
use proood_model::ModelConfig;

/// Arguments of `proood model`.
#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    #[command(subcommand)]
    command: ModelCommand,
}

#[derive(Debug, clap::Subcommand)]
enum ModelCommand {
    /// Parameters and FLOPs per frame of each part.
    Info {
        /// tiny or sgn.
        #[arg(long, default_value = "tiny")]
        config: String,
        /// Camera image WIDTHxHEIGHT the FLOPs are counted for.
        #[arg(long, default_value = "1226x370")]
        image: String,
    },
}

/// Prints the summary.
pub fn run(args: ModelArgs) -> Result<()> {
    match args.command {
        ModelCommand::Info { config, image } => {
            let c = ModelConfig::preset(&config)?;
            let (w, h) = super::synth::parse_image(&image)?;
            let s = c.summary([i64::from(h), i64::from(w)]);
            println!("model `{}`: label grid {:?}, feature grid {:?}, {} channels, image {w}x{h}\n", c.name, c.label_grid, c.feature_grid, c.feat_channels);
            print!("{}", s.to_markdown());
        }
    }
    Ok(())
}
