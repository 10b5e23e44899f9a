//! What the correlator reports: an [`Estimate`] per grid interval, with a [`Status`] and a
//! [`Reason`].

/// Speed of light in vacuum, in m/s.
pub const SPEED_OF_LIGHT_MPS: f64 = 299_792_458.0;

/// The state of the correlator for one interval.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Status {
    /// Collecting data for an acquisition; no estimate yet.
    Searching,
    /// Tracking a lock; the numbers are valid.
    Locked,
    /// Tracking, but the peak fell below the lock significance in this interval.
    Lost,
    /// An acquisition over the span that ends with this interval failed.
    Failed,
}

/// Why an interval has the status it has. The set is closed and documented; new codes may be
/// added.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Reason {
    /// `acquiring`: the interval is part of an acquisition span that is still collecting data.
    Acquiring,
    /// `no_significant_peak`: no correlation peak reached the acquisition threshold.
    NoSignificantPeak,
    /// `ambiguous_peak`: a second, separate peak came too close to the best one.
    AmbiguousPeak,
    /// `too_few_events`: a channel had too few tags, or the peak too few coincidences.
    TooFewEvents,
    /// `resolution_out_of_range`: the peak could not be refined to a width within the limit.
    ResolutionOutOfRange,
    /// `significance_dropped`: while tracking, the peak fell below the lock significance.
    SignificanceDropped,
}

impl Reason {
    /// The reason's stable snake_case code.
    pub fn code(self) -> &'static str {
        match self {
            Reason::Acquiring => "acquiring",
            Reason::NoSignificantPeak => "no_significant_peak",
            Reason::AmbiguousPeak => "ambiguous_peak",
            Reason::TooFewEvents => "too_few_events",
            Reason::ResolutionOutOfRange => "resolution_out_of_range",
            Reason::SignificanceDropped => "significance_dropped",
        }
    }
}

impl std::fmt::Display for Reason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.code())
    }
}

/// Known fixed latencies of the four detector channels, in ps (model.md section 8). A tag
/// reads the event time plus its channel's delay. All default to 0.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ChannelDelays {
    /// A local channel delay, in ps. Default 0.
    pub a_local_ps: f64,
    /// A remote channel delay, in ps. Default 0.
    pub a_remote_ps: f64,
    /// B local channel delay, in ps. Default 0.
    pub b_local_ps: f64,
    /// B remote channel delay, in ps. Default 0.
    pub b_remote_ps: f64,
}

impl ChannelDelays {
    /// What the delays add to the measured `T_AB`: `d_B,remote - d_A,local`.
    pub fn t_ab_ps(&self) -> f64 {
        self.b_remote_ps - self.a_local_ps
    }

    /// What the delays add to the measured `T_BA`: `d_A,remote - d_B,local`.
    pub fn t_ba_ps(&self) -> f64 {
        self.a_remote_ps - self.b_local_ps
    }

    /// The correction subtracted from `(T_AB - T_BA) / 2` for delta, in ps.
    pub fn delta_correction_ps(&self) -> f64 {
        (self.t_ab_ps() - self.t_ba_ps()) / 2.0
    }

    /// The correction subtracted from `T_AB + T_BA` for the round trip, in ps.
    pub fn round_trip_correction_ps(&self) -> f64 {
        self.t_ab_ps() + self.t_ba_ps()
    }

    pub(crate) fn validate(&self) -> Result<(), crate::CorrelateError> {
        for (name, v) in [
            ("delays.a_local_ps", self.a_local_ps),
            ("delays.a_remote_ps", self.a_remote_ps),
            ("delays.b_local_ps", self.b_local_ps),
            ("delays.b_remote_ps", self.b_remote_ps),
        ] {
            crate::error::check_range(name, v, -1e12, 1e12, "finite, |d| <= 1e12 ps")?;
        }
        Ok(())
    }
}

/// The link quantities derived from the two peaks (model.md section 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkSolution {
    /// `delta = (T_AB - T_BA)/2 - nonreciprocity`, delays removed, in ps.
    pub delta_ps: f64,
    /// `round_trip = T_AB + T_BA`, delays removed, in ps.
    pub round_trip_ps: f64,
    /// Standard error of delta, `sqrt(s_AB^2 + s_BA^2) / 2`, in ps. The round trip's is twice
    /// this.
    pub sigma_ps: f64,
    /// Fractional frequency offset of B's clock against A's, `y = d(delta)/dt_A`
    /// (model.md section 1). The peaks give `D = d(delta)/ds = (dT_AB/ds - dT_BA/ds) / 2` on
    /// B's clock `s`, and `y = D / (1 - D)` exactly, since `ds = (1 + y) dt_A`.
    pub freq_offset: f64,
    /// Range rate `v_rad = (dT_AB/ds + dT_BA/ds) c / 2`, in m/s.
    pub range_rate_mps: f64,
}

/// One peak's measured position, its standard error and its drift, at a common reference time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeakMeasure {
    /// Peak position (`T_AB` or `T_BA`), in ps.
    pub offset_ps: f64,
    /// Standard error of the position, in ps.
    pub sigma_ps: f64,
    /// Drift `dT/ds` of the peak (dimensionless).
    pub drift: f64,
}

impl LinkSolution {
    /// Combines the two peaks with the corrections (model.md section 1 for delta, round trip,
    /// `y` and `v_rad`; section 8 for the delays).
    pub fn from_peaks(
        ab: &PeakMeasure,
        ba: &PeakMeasure,
        nonreciprocity_ps: f64,
        delays: &ChannelDelays,
    ) -> LinkSolution {
        LinkSolution {
            delta_ps: (ab.offset_ps - ba.offset_ps) / 2.0
                - delays.delta_correction_ps()
                - nonreciprocity_ps,
            round_trip_ps: ab.offset_ps + ba.offset_ps - delays.round_trip_correction_ps(),
            sigma_ps: (ab.sigma_ps * ab.sigma_ps + ba.sigma_ps * ba.sigma_ps).sqrt() / 2.0,
            freq_offset: {
                let d = (ab.drift - ba.drift) / 2.0;
                d / (1.0 - d)
            },
            range_rate_mps: (ab.drift + ba.drift) / 2.0 * SPEED_OF_LIGHT_MPS,
        }
    }
}

/// One estimate on the grid of B's clock.
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    /// Index of the grid interval (0 is the one starting at the grid origin).
    pub interval: u64,
    /// Reference time on B's clock: the interval's centre, in ps.
    pub reference_time_ps: u64,
    /// The correlator's state for this interval.
    pub status: Status,
    /// Why, when the status is not [`Status::Locked`].
    pub reason: Option<Reason>,
    /// The link solution; `None` unless locked.
    pub solution: Option<LinkSolution>,
    /// The weaker direction's peak significance: (coincidences - accidentals) over the
    /// accidentals' Poisson spread (at least 1). 0 when nothing was measured.
    pub significance: f64,
    /// Coincidences counted in the windows of both directions.
    pub coincidences: u64,
    /// Estimated accidental coincidences among them (from side bands).
    pub accidentals: f64,
    /// The non-reciprocity that was subtracted from delta, in ps.
    pub nonreciprocity_ps: f64,
    /// The delay correction that was subtracted from delta, in ps.
    pub delay_correction_ps: f64,
    /// The delay correction that was subtracted from the round trip, in ps.
    pub round_trip_delay_correction_ps: f64,
}
