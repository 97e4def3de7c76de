//! Prints L1's camera maps as derived by `ati_camera::reflex_maps` (the points `sim-camera.toml`
//! carries): `cargo run -p ati-camera --example reflex_maps`.

use ati_camera::reflex_maps::MapConstants;

fn main() {
    let c = MapConstants::SIM_CAMERA;
    let show = |name: &str, p: [[f64; 2]; 2]| {
        println!("{name:<12} [[{:.6}, {:.7}], [{:.6}, {:.7}]]", p[0][0], p[0][1], p[1][0], p[1][1])
    };
    println!("pixels per analysis pixel N = {:.4}", c.model.pixels_per_output(c.width, c.height, 1.0));
    println!("f_px = {:.3}, SNR floor e = {:.4} e-/binned px", c.model.focal_px(c.width), c.snr_floor_electrons());
    show("t_safe_gyro", c.t_safe_gyro_points());
    show("t_safe_acc", c.t_safe_acc_points(160.0));
    show("t_safe_lux", c.t_safe_lux_points());
    show("iso_def", c.iso_def_points());
    for (w, v) in [
        ("gyro 2.1 rad/s", c.t_safe_gyro(2.1)),
        ("acc 2.4 m/s2", c.t_safe_acc(2.4)),
        ("lux 10", c.t_safe_lux(10.0)),
        ("lux 150", c.t_safe_lux(150.0)),
    ] {
        println!("T_safe({w}) = {:.3} ms", v * 1e3);
    }
    println!("ISO_def(10) = {:.0}, ISO_def(150) = {:.0}", c.iso_def(10.0), c.iso_def(150.0));
}
