fn main() -> std::process::ExitCode {
    aquadepth::cli::main()
}
