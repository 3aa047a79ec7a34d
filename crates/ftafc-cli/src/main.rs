//! `ftafc`: the command line of the ftafc library (everything is in the `ftafc_cli` library,
//! so that it compiles while the `ftafc` library is still being optimised).

fn main() -> std::process::ExitCode {
    ftafc_cli::main()
}
