fn main() -> std::process::ExitCode {
    quadapt::cli::main()
}
