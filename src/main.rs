fn main() {
    std::process::exit(grainbreak::cli::main());
}
