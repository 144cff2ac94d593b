//! The `transmotion` binary; the command line lives in `commands/`, the
//! tools it uses in this crate's library (`transmotion_cli`).

mod commands;

fn main() -> std::process::ExitCode {
    commands::main()
}
