//! Records the target triple the CLI is built for (`limber --version`).
fn main() {
    let target = std::env::var("TARGET").unwrap_or_else(|_| "unknown-target".into());
    println!("cargo:rustc-env=LIMBER_BUILD_TARGET={target}");
    println!("cargo:rerun-if-changed=build.rs");
}
