//! `uvs-bridge`: the bridge service.

fn main() {
    let _ = zenoh::Config::default();
}
