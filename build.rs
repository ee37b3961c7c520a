//! Records the git commit of the checkout (if any) so that every file g2sd writes names the code
//! that wrote it; with the `mujoco` feature, also embeds the folder of `libmujoco.so` as an rpath
//! so that the binaries, tests and benches find the library without `LD_LIBRARY_PATH`.
use std::process::Command;

fn main() {
    let commit = Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    println!("cargo:rustc-env=G2SD_GIT_COMMIT={commit}");
    println!("cargo:rerun-if-changed=.git/HEAD");
    println!("cargo:rerun-if-changed=.git/refs/heads");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_some() {
        mujoco_rpath();
    }
}

/// The library's folder comes from `MUJOCO_DYNAMIC_LINK_DIR` (set by `.cargo/config.toml` to
/// `third_party/mujoco/`, where `scripts/setup-mujoco` installs it); mujoco-rs links against it,
/// this makes the loader find it at run time.
fn mujoco_rpath() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") else {
        println!(
            "cargo:warning=MUJOCO_DYNAMIC_LINK_DIR is not set; run scripts/setup-mujoco and build from the repository"
        );
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    if !dir.join("libmujoco.so").is_file() {
        panic!(
            "the `mujoco` feature needs MuJoCo 3.17.0: {} has no libmujoco.so; run scripts/setup-mujoco first",
            dir.display()
        );
    }
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
}
