//! Batched MuJoCo tasks with Gymnasium v5 semantics (feature `mujoco`).

#[cfg(test)]
mod tests {
    use mujoco_rs::prelude::*;

    /// A one-hinge pendulum written here, only to prove the library links and steps.
    const PENDULUM: &str = r#"<mujoco><worldbody><body><joint name="h" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 -1" size="0.05"/></body></worldbody></mujoco>"#;

    #[test]
    fn library_links_and_a_released_pendulum_falls() {
        let model = MjModel::from_xml_string(PENDULUM).expect("model compiles");
        let mut data = model.make_data();
        data.qpos_mut()[0] = 0.5;
        for _ in 0..10 {
            data.step();
        }
        // Gravity pulls the tilted pendulum back towards the bottom: the angle shrinks.
        assert!(data.qpos()[0] < 0.5 && data.qvel()[0] < 0.0);
    }
}
