//! Build script: with the `mujoco` feature, checks that MuJoCo is provisioned and writes its
//! folder into the rpath of every binary, test and benchmark, so they find `libmujoco.so`
//! from any working directory without `LD_LIBRARY_PATH`; with the `python` feature the
//! extension module also finds the `mujoco` wheel's copy next to it in `site-packages`.

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-env-changed=MUJOCO_STATIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none()
        || std::env::var_os("MUJOCO_STATIC_LINK_DIR").is_some()
    {
        return;
    }
    let hint = "run `cargo xtask provision` (or either README command: `cargo xtask run -- ...`, \
                `cargo xtask test`) to fetch MuJoCo 3.17.0 into .mujoco/, or build without it: \
                `--no-default-features`";
    let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") else {
        panic!("MUJOCO_DYNAMIC_LINK_DIR is not set; {hint}");
    };
    let dir = std::path::PathBuf::from(dir);
    if !dir.join("libmujoco.so").is_file() {
        panic!(
            "MuJoCo is not provisioned: {} holds no libmujoco.so; {hint}",
            dir.display()
        );
    }
    println!(
        "cargo::rerun-if-changed={}",
        dir.join("libmujoco.so").display()
    );
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
    if std::env::var_os("CARGO_FEATURE_PYTHON").is_some() {
        // The Python extension (`site-packages/oac2/_oac2.abi3.so`) loads the library of the
        // `mujoco==3.17.0` wheel it depends on: `site-packages/mujoco/libmujoco.so.3.17.0`
        // (the library's soname), so there is no second copy. The link folder above comes
        // first in the run path, but the Python build gives it only a `libmujoco.so` link
        // for the linker, no file of the soname's name, so the loader never takes it there.
        // (Binaries built with the feature get the entry too; it points nowhere for them.)
        println!("cargo::rustc-link-arg=-Wl,-rpath,$ORIGIN/../mujoco");
    }
}
