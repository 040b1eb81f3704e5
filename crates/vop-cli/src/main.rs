//! The `vop` binary: runs one command line through [`vop_cli::run_args`] and maps the outcome
//! to the exit code (0 success, 1 usage or input error, 2 failure).

use std::process::ExitCode;

fn main() -> ExitCode {
    match vop_cli::run_args(std::env::args_os()) {
        Ok(vop_cli::Outcome::Done) => ExitCode::SUCCESS,
        Ok(vop_cli::Outcome::Printed(text)) => {
            print!("{text}");
            ExitCode::SUCCESS
        }
        Err(f) if f.message.starts_with("error:") => {
            // clap's own usage errors already carry their prefix and hints.
            eprintln!("{}", f.message);
            ExitCode::from(f.code)
        }
        Err(f) => {
            eprintln!("vop: error: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}
