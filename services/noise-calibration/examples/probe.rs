#![allow(missing_docs, clippy::unwrap_used)]
use breadcrumb_camera_model::FisheyeCamera;
use breadcrumb_noise_calibration::Simulator;
use nalgebra::Vector3;
fn main() {
    let sim = Simulator::new(FisheyeCamera::default_camera(), 0.1143, std::env::args().nth(1).map_or(0.15, |s| s.parse().unwrap())).unwrap();
    for p in [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.5, 1.5, 0.25], [0.0, 1.5, 0.25], [1.5, 0.0, 0.25], [0.0,1.5,2.0], [1.5,1.5,2.0]] {
        let t = std::time::Instant::now();
        let o = sim.simulate(&Vector3::from(p), 0.0, 4000, 1, 0).unwrap();
        let dt = t.elapsed();
        match o.stats() {
            Some(s) => println!("{p:?} {:?} eig {:?} angle {:.2} failed {} mean {:?}", dt, s.eigenvalues, s.angle_deg, s.failed_samples, s.mean),
            None => println!("{p:?} {:?} {o:?}", dt),
        }
    }
}
