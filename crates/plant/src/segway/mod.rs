//! Nonlinear Segway-like robot (thesis A.2): a wheeled inverted pendulum on two DC gearmotors.
//!
//! The controllers are designed on the linear A.2 model; this plant is what they really face:
//! the full Lagrangian dynamics, encoder quantization, IMU noise, voltage saturation and a
//! robot that can fall over.
//!
//! # Model
//!
//! Generalized coordinates: wheel angle θ (absolute, so the travelled distance is R θ) and
//! body tilt ψ from the vertical, both positive in the direction of travel. State
//! x = (θ, ψ, θ', ψ'), the coordinates of the A.2 design model. With the two wheels and the
//! two motors lumped together (no steering), the Lagrangian gives
//!
//! ```text
//! M11 θ'' + M12(ψ) ψ'' = M R L sin ψ ψ'^2 + τ - b_w θ'
//! M12(ψ) θ'' + M22 ψ'' = M g L sin ψ - τ
//! M11 = (m_w + M) R^2 + J_w + 2 n^2 J_m,  M12 = M R L cos ψ - 2 n^2 J_m,
//! M22 = M L^2 + J_b + 2 n^2 J_m
//! τ = 2 n K_t (u - n K_b (θ' - ψ')) / R_a - 2 b_m (θ' - ψ')
//! ```
//!
//! The motor torque acts between body and wheel, so back-EMF and gear friction see the
//! relative rate θ' - ψ'; armature inductance is neglected (electrical time constant far
//! below the sampling period). The reflected rotor inertia 2 n^2 J_m dominates M R L, which
//! makes M12 negative: that is what gives the wheel row of A.2 its positive tilt coupling.
//!
//! # Parameters ([`SegwayParams::A2`])
//!
//! Calibrated (least squares on the relative errors) so that the linearization at upright,
//! ZOH-sampled at 10 ms, reproduces A_ol and B_ol of A.2; R and n are from A.2/A.4, the body
//! mass, wheel mass and armature resistance were chosen, the rest fitted. Plausible for the
//! robot of figure A.2 but not measured on it.
//!
//! | symbol | field | value | unit | source |
//! |---|---|---|---|---|
//! | R | `wheel_radius` | 0.034 | m | A.2 |
//! | m_w | `wheel_mass` | 0.1 | kg (both wheels) | chosen |
//! | J_w | `wheel_inertia` | 5.78e-5 | kg m² (both, = m_w R²/2) | chosen |
//! | M | `body_mass` | 1.3 | kg | chosen |
//! | L | `com_height` | 0.02929 | m (axle to COM) | fitted |
//! | J_b | `body_inertia` | 2.043e-3 | kg m² (pitch, about the COM) | fitted |
//! | n | `gear_ratio` | 30 | – | A.4 (Pololu 30:1) |
//! | J_m | `rotor_inertia` | 6.864e-6 | kg m² (per motor, motor side) | fitted |
//! | K_t | `torque_constant` | 0.01392 | N m/A | fitted |
//! | K_b | `back_emf_constant` | 0.01392 | V s/rad (= K_t in SI) | fitted |
//! | R_a | `armature_resistance` | 8.0 | Ω (incl. driver) | chosen |
//! | b_m | `gear_friction` | 0.01544 | N m s/rad (per motor, wheel side) | fitted |
//! | b_w | `rolling_friction` | 2.404e-3 | N m s/rad (wheel to ground) | fitted |
//! | g | `gravity` | 9.81 | m/s² | |
//!
//! # Linearization residuals
//!
//! Relative error (linearized-and-sampled minus A.2, over A.2) per entry of [A_ol | B_ol]
//! at T = 10 ms, from the test `linearization_reproduces_a2`; entries of magnitude below
//! 0.01 (marked *) are printed with 4 decimals in A.2, so their rounding alone is up to 50 %.
//! A(0,3) and B(1) differ by more than rounding: the ZOH of a mechanical model gives about
//! T²/2 times the acceleration entry (1.7e-4 and -1.6e-4 here, since the voltage and the tilt
//! rate act through the accelerations only), so the printed 0.0001 and especially -0.001
//! look like misprints (see `builtin::SEGWAY_K`).
//!
//! ```text
//! entry      A.2      model    rel.err
//! A(0,0)  +1.0000  +1.000000  +0.00%
//! A(0,1)  +0.0022  +0.002172  -1.29%*
//! A(0,2)  +0.0098  +0.009810  +0.10%*
//! A(0,3)  +0.0001  +0.000178  +77.58%*
//! B(0)    +0.0002  +0.000239  +19.39%*
//! A(1,1)  +1.0027  +1.002744  +0.00%
//! A(1,2)  +0.0001  +0.000100  +0.06%*
//! A(1,3)  +0.0099  +0.009895  -0.05%*
//! B(1)    -0.0010  -0.000160  -84.01%*
//! A(2,1)  +0.4345  +0.434885  +0.09%
//! A(2,2)  +0.9624  +0.962400  +0.00%
//! A(2,3)  +0.0359  +0.035884  -0.04%
//! B(2)    +0.0472  +0.047258  +0.12%
//! A(3,1)  +0.5488  +0.548314  -0.09%
//! A(3,2)  +0.0198  +0.019817  +0.09%
//! A(3,3)  +0.9801  +0.980127  +0.00%
//! B(3)    -0.0317  -0.031702  +0.01%
//! (A(i,0) = 0 for i > 0 in both.)
//! ```
//!
//! # Sensors
//!
//! - Wheel encoder: the motor encoder reads the wheel angle relative to the body, θ - ψ,
//!   quantized to 1920 counts per wheel revolution (64 counts per motor revolution in 4x
//!   quadrature, times the 30:1 gearbox). The wheel rate is the count difference over the last
//!   period, as a microcontroller computes it. Absolute θ and θ' add the IMU tilt and rate.
//! - IMU (MPU6050 class): tilt with Gaussian noise σ = 1e-3 rad (a complementary filter's
//!   output), tilt rate with σ = 1e-3 rad/s (gyro noise density 0.005 °/s/√Hz over ~100 Hz).
//! - One reading per sample, drawn when the sample begins (at reset and after each step) from a
//!   `ChaCha8Rng` seeded by the plant's seed: the controller's
//!   [`Plant::measure`](crate::Plant::measure) and the inner loop see the same reading, and
//!   the same seed gives bit-identical readings.
//!
//! # Actuation and falling
//!
//! The motor voltage saturates at ±11 V (battery/driver) and is held over the period; RK4
//! integrates with an internal step of at most 0.5 ms. A tilt beyond π/2 means the body
//! touched the ground: [`Plant::fallen`](crate::Plant::fallen) becomes true and the state is frozen there.

pub(crate) mod linear;
mod params;
mod robot;
mod sensors;
#[cfg(test)]
mod tests;

pub use params::SegwayParams;
pub use robot::{MAX_INTERNAL_STEP, NonlinearSegway, VOLTAGE_LIMIT};
pub use sensors::SensorModel;
