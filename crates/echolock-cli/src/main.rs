//! `echolock`: measure spin polarisation in spin-echo spectrometers, simulated or real.
//!
//! Exit codes: 0 success; 2 bad input (arguments, configuration, data files), with a
//! one-line message naming what was wrong; 1 any other failure (e.g. a file that cannot be
//! written).

use clap::{Parser, Subcommand};
use echolock_cli::commands::{
    board, calibrate, compare, figures, four_point, harmonics, isf, log, monitor, response,
    simulate,
};
use echolock_cli::config_args::ConfigArgs;
use echolock_cli::error::CliError;
use echolock_cli::{files, format, out};

/// Spin polarisation in spin-echo experiments: four-point and spin-rotator (lock-in) methods,
/// an instrument simulator, the apparatus response, and the board link.
#[derive(Parser, Debug)]
#[command(name = "echolock", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Memory the file readers may use (the file, inflated `.mat` variables, every value
    /// read), e.g. `256M`, `2G`: a file that needs more is refused before it is read.
    #[arg(long, global = true, value_name = "BYTES", default_value = "512M")]
    max_memory: String,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a simulated measurement (default: the spin-rotator on the paper's instrument) and
    /// write its time series, summary and figures.
    Simulate(simulate::SimulateArgs),
    /// Sweep the sawtooth amplitude and report the 1f, 2f and 3f components of the detector
    /// signal (`fig:perfectampcomponents`).
    Harmonics(harmonics::HarmonicsArgs),
    /// Regenerate the paper's figures (and new ones) from simulation, with an index.
    Figures(figures::FiguresArgs),
    /// Four-point method against spin-rotator at equal beam time (Monte Carlo), against the
    /// Cramér–Rao limit.
    Compare(compare::CompareArgs),
    /// Boards: a virtual board on a pseudo-terminal (`virtual`), and commands to a board
    /// (`set`, `get`, `reset`).
    Board(board::BoardArgs),
    /// Record a board's frames to a file (JSON lines), with a live status line.
    Log(log::LogArgs),
    /// A live view of a board (or a virtual one) in the browser, with its settings and a
    /// recording; prints the page's URL first.
    Monitor(monitor::MonitorArgs),
    /// The apparatus response function: square-wave measurement and fit of H(s).
    Response(response::ResponseArgs),
    /// Reduce a facility four-point measurement (dy file: `.mat`, or CSV export with its
    /// JSON sidecar) the facility's way, with uncertainties.
    Fourpoint(four_point::FourpointArgs),
    /// Fit a calibration scan: ω, σ, amplitude, offset, phase, beam energy and spread.
    Calibrate(calibrate::CalibrateArgs),
    /// Intermediate scattering functions: fit P(t) per file, the jump model per
    /// temperature and the Arrhenius law (raw dy files reduced here, or processed ISF files).
    Isf(isf::IsfArgs),
    /// Configuration files.
    Config {
        #[command(subcommand)]
        command: ConfigCommand,
    },
}

#[derive(Subcommand, Debug)]
enum ConfigCommand {
    /// Print the fully resolved configuration (TOML).
    Show {
        #[command(flatten)]
        config: ConfigArgs,
    },
}

fn run(cli: Cli) -> Result<(), CliError> {
    let max_memory = echolock_facility::limits::parse_bytes(&cli.max_memory).map_err(|e| {
        CliError::input(format!(
            "--max-memory = {}: {e}; give bytes with an optional unit K, M, G or T (default 512M)",
            format::truncated(&cli.max_memory)
        ))
    })?;
    echolock_facility::limits::set_max_memory_bytes(max_memory);
    match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Harmonics(a) => harmonics::run(a),
        Command::Figures(a) => figures::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Board(a) => board::run(a),
        Command::Log(a) => log::run(a),
        Command::Monitor(a) => monitor::run(a),
        Command::Response(a) => response::run(a),
        Command::Fourpoint(a) => four_point::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Isf(a) => isf::run(a),
        Command::Config {
            command: ConfigCommand::Show { config },
        } => {
            let c = config.load()?;
            out::text(&echolock_runs::config_file::to_toml(&c));
            Ok(())
        }
    }
}

fn main() {
    let cli = Cli::parse();
    // Outputs are staged (`files`): renamed into place together on success, removed on
    // failure, so that a failed command leaves the previous outputs as they were.
    if let Err(e) = run(cli).and_then(|()| files::commit()) {
        files::discard();
        eprintln!("echolock: {e}");
        std::process::exit(e.code());
    }
}
