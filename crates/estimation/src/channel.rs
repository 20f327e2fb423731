//! The wireless channel of thesis 6.1.2-6.1.3: Rayleigh fading (received power s_i r_i P_i with
//! r_i ~ Exp(1), eq. 6.10), AWGN of power sigma^2, and the simple (6.12) and SIC (6.14)
//! receivers with reception threshold alpha (6.11).

use std::fmt;
use std::str::FromStr;

use rand::Rng;
use rand_distr::Exp1;
use serde::Serialize;

use crate::error::{EstimationError, check_non_negative, check_positive};

/// Most sensors an outcome bitmask and the numerical integration handle.
pub const MAX_SENSORS: usize = 8;

/// The receiver design.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Receiver {
    /// Every packet decoded against the interference of all others (6.12).
    Simple,
    /// Successive interference cancellation: strongest first, decoded packets subtracted (6.14).
    Sic,
}

impl FromStr for Receiver {
    type Err = EstimationError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "simple" => Ok(Receiver::Simple),
            "sic" => Ok(Receiver::Sic),
            other => Err(EstimationError::parameter(
                "receiver",
                format!("`{other}`: expected `simple` or `sic`"),
            )),
        }
    }
}

impl fmt::Display for Receiver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Receiver::Simple => "simple",
            Receiver::Sic => "sic",
        })
    }
}

/// Channel parameters shared by all sensors, and each sensor's slow-fading gain.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Channel {
    /// Reception threshold alpha on the SINR (6.11).
    pub alpha: f64,
    /// Background noise power sigma^2 at the receiver.
    pub noise: f64,
    /// Slow-fading channel power gains s_i, one per sensor.
    pub gains: Vec<f64>,
    /// The receiver design.
    pub receiver: Receiver,
}

impl Channel {
    /// Number of sensors.
    pub fn sensors(&self) -> usize {
        self.gains.len()
    }

    /// Refuses alpha <= 0, negative noise or gains, and more than [`MAX_SENSORS`] sensors.
    pub fn validate(&self) -> Result<(), EstimationError> {
        check_positive("alpha", self.alpha)?;
        check_non_negative("noise", self.noise)?;
        if self.gains.is_empty() || self.gains.len() > MAX_SENSORS {
            return Err(EstimationError::parameter(
                "gains",
                format!("{} sensors: expected 1 to {MAX_SENSORS}", self.gains.len()),
            ));
        }
        for &g in &self.gains {
            check_positive("gains", g)?;
        }
        Ok(())
    }

    /// Refuses a power vector of the wrong length or with negative entries.
    pub fn validate_powers(&self, powers: &[f64]) -> Result<(), EstimationError> {
        if powers.len() != self.gains.len() {
            return Err(EstimationError::parameter(
                "powers",
                format!("{} powers for {} gains", powers.len(), self.gains.len()),
            ));
        }
        for &p in powers {
            check_non_negative("powers", p)?;
        }
        Ok(())
    }

    /// The mean received powers s_i P_i.
    pub fn means(&self, powers: &[f64]) -> Vec<f64> {
        self.gains.iter().zip(powers).map(|(s, p)| s * p).collect()
    }

    /// The arrival outcome (bit i set iff sensor i's packet is decoded) for received powers.
    pub fn decode(&self, received: &[f64]) -> u32 {
        let total: f64 = received.iter().sum();
        match self.receiver {
            Receiver::Simple => {
                let mut mask = 0;
                for (i, &x) in received.iter().enumerate() {
                    if x > 0.0 && x > self.alpha * (total - x + self.noise) {
                        mask |= 1 << i;
                    }
                }
                mask
            }
            Receiver::Sic => {
                let mut order: Vec<usize> = (0..received.len()).collect();
                order.sort_by(|&i, &j| received[j].total_cmp(&received[i]));
                let mut rest = total;
                let mut mask = 0;
                for i in order {
                    let x = received[i];
                    rest -= x;
                    // Only the packets not yet decoded (the weaker ones) interfere.
                    if x > 0.0 && x > self.alpha * (rest.max(0.0) + self.noise) {
                        mask |= 1 << i;
                    } else {
                        // A weaker packet sees at least the same interference and less power.
                        break;
                    }
                }
                mask
            }
        }
    }

    /// One fading draw and its outcome for transmit powers `powers`.
    pub fn sample<R: Rng>(&self, powers: &[f64], rng: &mut R) -> u32 {
        let mut received = [0.0; MAX_SENSORS];
        for (i, (s, p)) in self.gains.iter().zip(powers).enumerate() {
            let r: f64 = rng.sample(Exp1);
            received[i] = s * r * p;
        }
        self.decode(&received[..powers.len()])
    }
}

/// The outcome's label: gamma_1 gamma_2 ... as digits ("10": sensor 1 received, 2 lost).
pub fn outcome_label(mask: u32, sensors: usize) -> String {
    (0..sensors)
        .map(|i| if mask & (1 << i) != 0 { '1' } else { '0' })
        .collect()
}
