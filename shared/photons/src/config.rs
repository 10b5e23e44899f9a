//! The parameters of an emulated link: parties, detectors, clocks, channel, light time.

use skyclock_sky::link::LinkModel;
use skyclock_sky::scenario::LightTime;
use skyclock_sky::{Constellation, Link, Scenario, State};

use crate::clock::{ClockModel, ClockSpec};
use crate::error::PhotonError;
use crate::motion::Motion;

/// One detector channel (model.md section 8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detector {
    /// Detection efficiency kappa, in (0, 1]. Default 0.5.
    pub kappa: f64,
    /// RMS Gaussian timing jitter, ps. Default 350 (SPAD).
    pub jitter_ps: f64,
    /// Dark-count rate, 1/s. Default 500.
    pub dark_hz: f64,
    /// Background-light rate, 1/s. Default 0 on local detectors, 1e5 on remote ones (daytime).
    pub background_hz: f64,
    /// Dead time after each detection, ps (non-paralysable). Default 50 ns.
    pub dead_time_ps: f64,
    /// Fixed instrument delay (cable, electronics) added to every tag, ps. Default 0.
    pub delay_ps: f64,
}

impl Detector {
    /// The default link workload's local detector: kappa 0.5, 350 ps jitter, 500 dark counts/s,
    /// no background, 50 ns dead time.
    pub fn default_local() -> Detector {
        Detector {
            kappa: 0.5,
            jitter_ps: 350.0,
            dark_hz: 500.0,
            background_hz: 0.0,
            dead_time_ps: 50_000.0,
            delay_ps: 0.0,
        }
    }

    /// The default link workload's remote detector: as local, plus 1e5 background counts/s.
    pub fn default_remote() -> Detector {
        Detector {
            background_hz: 1e5,
            ..Detector::default_local()
        }
    }
}

/// One party: its source, its two detectors, its time tagger and its clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Party {
    /// SPDC pair rate of its source, pairs/s. Default 1e7.
    pub source_rate_hz: f64,
    /// The detector of its own photons.
    pub local: Detector,
    /// The detector of photons from the other party.
    pub remote: Detector,
    /// Time-tagger resolution, ps (tags are multiples of it). Default 1.
    pub resolution_ps: u64,
    /// Its clock.
    pub clock: ClockModel,
    /// Seed of its clock's noise (clocks belong to nodes).
    pub node_seed: u64,
    /// Where it is.
    pub motion: Motion,
}

/// The channel transmission of each direction, without detectors (model.md section 3).
#[derive(Debug, Clone, PartialEq)]
pub enum Channel {
    /// Constant transmissions, for lab links.
    Constant {
        /// A to B.
        t_ab: f64,
        /// B to A.
        t_ba: f64,
    },
    /// The sky model's diffraction and atmosphere, zero when the parties do not see each other.
    Sky(LinkModel),
}

/// Which party of a link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    /// Party A (the ground station, or the satellite with the smaller (m, k)).
    A,
    /// Party B.
    B,
}

impl Side {
    /// The other party.
    pub fn other(self) -> Side {
        match self {
            Side::A => Side::B,
            Side::B => Side::A,
        }
    }

    /// The word that keys this side's random streams.
    pub(crate) fn key_word(self) -> u64 {
        match self {
            Side::A => 0xA,
            Side::B => 0xB,
        }
    }
}

/// Everything the emulator needs for one link. Both parties' processes hold the same config
/// and the same `link_seed`; each then emulates only its own detectors.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkConfig {
    /// Party A.
    pub a: Party,
    /// Party B.
    pub b: Party,
    /// Channel transmissions.
    pub channel: Channel,
    /// Light-time model: reciprocal `L/c` (paper profile) or exact.
    pub light_time: LightTime,
    /// The seed shared by both parties, from which pair births are drawn.
    pub link_seed: u64,
    /// Jitter is Gaussian truncated at this many sigma, so that batch edges are exact. Default 5.
    pub jitter_truncation_sigma: f64,
    /// Length of the time slots by which the counter-based generator addresses births, ps; the
    /// exact light time and transmission are evaluated at every slot edge and interpolated
    /// linearly inside. Default 100 us: the interpolation error is below
    /// `|d2(tau)/dt2| h^2 / 8`, about 1e-4 ps for a LEO pass.
    pub slot_ps: i64,
    /// Upper bound on how fast any light time changes, |d(tau)/dt| (range rate over c), which
    /// sets the generation margins. Default 1e-4 (30 km/s).
    pub max_light_time_rate: f64,
    /// How far back, in dead times, generation first looks for the gap that starts a
    /// detector's dead-time chain afresh (doubled until one is found). Default 64.
    pub dead_time_lookback: f64,
}

impl LinkConfig {
    /// The party on `side`.
    pub fn party(&self, side: Side) -> &Party {
        match side {
            Side::A => &self.a,
            Side::B => &self.b,
        }
    }

    /// The default link workload of issue 3 for a sky-model link: R = 1e7 pairs/s per source;
    /// background 1e5/s on the remote detectors of ground links (none on links between
    /// satellites, which look at dark space) and 500 dark counts/s on every detector; 350 ps
    /// jitter; 1 ps tags; 50 ns dead time; kappas, channel and light time from the scenario.
    pub fn from_sky(s: &Scenario, link: &Link, link_seed: u64) -> LinkConfig {
        let c = Constellation::new(s);
        let l = &s.link;
        // A node has one clock, the same on every link it serves: its scenario spec and its
        // node seed.
        let party = |motion: Motion, kappa: f64, node_seed: u64, spec: ClockSpec| Party {
            source_rate_hz: l.source_rate_hz,
            local: Detector {
                kappa,
                ..Detector::default_local()
            },
            remote: Detector {
                kappa,
                ..Detector::default_remote()
            },
            resolution_ps: 1,
            clock: ClockModel::from_spec(spec),
            node_seed,
            motion,
        };
        let (a, b, channel) = match link {
            Link::Ground { station, sat } => (
                party(
                    Motion::Station(station.clone()),
                    l.kappa_ground,
                    station_node_seed(station),
                    s.clocks.station(&station.name),
                ),
                party(
                    Motion::Satellite {
                        constellation: c.clone(),
                        id: *sat,
                    },
                    l.kappa_sat,
                    sat_node_seed(*sat),
                    s.clocks.satellite(*sat),
                ),
                Channel::Sky(LinkModel::ground(s, c.telescope_m(*sat))),
            ),
            Link::Sat { a, b } => (
                party(
                    Motion::Satellite {
                        constellation: c.clone(),
                        id: *a,
                    },
                    l.kappa_sat,
                    sat_node_seed(*a),
                    s.clocks.satellite(*a),
                ),
                party(
                    Motion::Satellite {
                        constellation: c.clone(),
                        id: *b,
                    },
                    l.kappa_sat,
                    sat_node_seed(*b),
                    s.clocks.satellite(*b),
                ),
                Channel::Sky(LinkModel::sat(s, c.telescope_m(*a), c.telescope_m(*b))),
            ),
        };
        // A satellite's telescope aimed at another satellite looks at dark space, not at a
        // sunlit sky or Earth: no background light, dark counts only (docs/model.md section
        // 8). With the ground links' 1e5 /s, the weak links between satellites (1e-4
        // transmission over thousands of km) would drown in accidentals.
        let (mut a, mut b) = (a, b);
        if matches!(link, Link::Sat { .. }) {
            a.remote.background_hz = 0.0;
            b.remote.background_hz = 0.0;
        }
        LinkConfig {
            a,
            b,
            channel,
            light_time: l.light_time,
            link_seed,
            jitter_truncation_sigma: 5.0,
            slot_ps: 100_000_000,
            max_light_time_rate: 1e-4,
            dead_time_lookback: 64.0,
        }
    }

    /// Channel transmissions (T_AB, T_BA) with the parties in the given states.
    pub fn transmissions(&self, a: &State, b: &State) -> (f64, f64) {
        match &self.channel {
            Channel::Constant { t_ab, t_ba } => (*t_ab, *t_ba),
            Channel::Sky(model) => {
                if model.visible(a, b) {
                    let range = (a.pos_eci_m - b.pos_eci_m).norm();
                    model.transmissions(a, b, range)
                } else {
                    (0.0, 0.0)
                }
            }
        }
    }

    /// Checks every parameter, naming the first that is wrong.
    pub fn validate(&self) -> Result<(), PhotonError> {
        for (side, p) in [("a", &self.a), ("b", &self.b)] {
            check(
                &format!("{side}.source_rate_hz"),
                p.source_rate_hz,
                0.0,
                1e10,
            )?;
            for (name, d) in [("local", &p.local), ("remote", &p.remote)] {
                let f = |x: &str| format!("{side}.{name}.{x}");
                check(&f("kappa"), d.kappa, 0.0, 1.0)?;
                check(&f("jitter_ps"), d.jitter_ps, 0.0, 1e6)?;
                check(&f("dark_hz"), d.dark_hz, 0.0, 1e9)?;
                check(&f("background_hz"), d.background_hz, 0.0, 1e9)?;
                check(&f("dead_time_ps"), d.dead_time_ps, 0.0, 1e9)?;
                check(&f("delay_ps"), d.delay_ps, -1e9, 1e9)?;
            }
            check(
                &format!("{side}.resolution_ps"),
                p.resolution_ps as f64,
                1.0,
                1e6,
            )?;
            let c = &p.clock;
            check(&format!("{side}.clock.offset_ps"), c.offset_ps, -1e15, 1e15)?;
            check(
                &format!("{side}.clock.freq_offset"),
                c.freq_offset,
                -1e-3,
                1e-3,
            )?;
            check(
                &format!("{side}.clock.white_phase_rms_ps"),
                c.white_phase_rms_ps,
                0.0,
                1e6,
            )?;
            check(
                &format!("{side}.clock.white_phase_cell_ps"),
                c.white_phase_cell_ps,
                1.0,
                1e15,
            )?;
            check(
                &format!("{side}.clock.random_walk_ps_per_sqrt_s"),
                c.random_walk_ps_per_sqrt_s,
                0.0,
                1e6,
            )?;
            check(
                &format!("{side}.clock.random_walk_step_s"),
                c.random_walk_step_s,
                1e-6,
                1e3,
            )?;
            check(
                &format!("{side}.clock.noise_step_ps"),
                c.noise_step_ps,
                1e3,
                1e12,
            )?;
            c.spec.validate().map_err(|e| PhotonError::OutOfRange {
                field: format!("{side}.clock.spec: {e}"),
                value: f64::NAN,
                allowed: "a valid clock spec".into(),
            })?;
        }
        if let Channel::Constant { t_ab, t_ba } = self.channel {
            check("channel.t_ab", t_ab, 0.0, 1.0)?;
            check("channel.t_ba", t_ba, 0.0, 1.0)?;
        }
        check(
            "jitter_truncation_sigma",
            self.jitter_truncation_sigma,
            1.0,
            20.0,
        )?;
        check("slot_ps", self.slot_ps as f64, 1e6, 1e12)?;
        check("max_light_time_rate", self.max_light_time_rate, 1e-9, 1e-2)?;
        check("dead_time_lookback", self.dead_time_lookback, 1.0, 1e6)?;
        Ok(())
    }
}

/// The clock-noise seed of a ground station: clocks belong to nodes, so every link of the
/// station sees the same clock. Keyed by the station's name.
pub fn station_node_seed(station: &skyclock_sky::Station) -> u64 {
    let words: Vec<u64> = station.name.bytes().map(u64::from).collect();
    crate::rng::key(&[&[0x57A7_u64][..], &words].concat())
}

/// The clock-noise seed of a satellite, keyed by its (orbit, index).
pub fn sat_node_seed(id: skyclock_sky::SatId) -> u64 {
    crate::rng::key(&[0x5A7_u64, id.orbit as u64, id.index as u64])
}

fn check(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), PhotonError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(PhotonError::OutOfRange {
            field: field.to_string(),
            value: v,
            allowed: format!("{lo} to {hi}"),
        })
    }
}

impl Side {
    /// `a` or `b`.
    pub fn name(self) -> &'static str {
        match self {
            Side::A => "a",
            Side::B => "b",
        }
    }
}
