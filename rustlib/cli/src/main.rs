fn main() {
    println!("limber {}", env!("CARGO_PKG_VERSION"));
}
