//! skyclock's plotting plumbing, shared by the services and the offline CLI so that nobody
//! copies it: plain numbers in, PNG files out (plotters' bitmap backend).
//!
//! - [`fonts`]: DejaVu Sans from the `dejavu` crate, registered once with plotters' font
//!   table, because CI machines have no system fonts.
//! - [`timeseries`]: a titled figure of two stacked panels over one time axis, with points and
//!   error bars, bands, reference lines, shaded spans on the time axis and a legend per panel;
//!   and a figure that only says why there is nothing to plot.
//! - [`estimates`]: the correlator's figure of one link, without the truth: the residual of the
//!   delta estimates from the fitted clock model, and sigma, over time.
//! - [`carriers`]: which links carried a time scale: a row per link, its sync sessions over
//!   time, locked or missed.
//! - [`truth_error`]: the run summary's figure of one link: the estimate's error against the
//!   truth with its 1 and 3 sigma bands.
//!
//! It must not depend on the wire types, the pipeline or the physics crates: the callers turn
//! their data into the plain structs here, which keeps the CLI free of iceoryx2.
//!
//! ```
//! use skyclock_plots::timeseries::message_png;
//!
//! let path = std::env::temp_dir().join("skyclock-plots-doctest.png");
//! message_png(&path, "ny-0-3: delta estimates", &["no lock: 0 of 40 estimates locked"]).unwrap();
//! assert!(std::fs::metadata(&path).unwrap().len() > 1000);
//! ```
#![deny(missing_docs)]

use std::path::PathBuf;

pub mod carriers;
pub mod estimates;
pub mod fonts;
pub mod ticks;
pub mod timeseries;
pub mod truth_error;

/// Why a figure could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// The DejaVu Sans font bundled in the `dejavu` crate did not parse as a font.
    #[error("the bundled DejaVu Sans font could not be parsed")]
    Font,
    /// plotters failed to draw or to write the PNG.
    #[error("drawing {}: {message}", path.display())]
    Draw {
        /// The PNG being made.
        path: PathBuf,
        /// plotters' error.
        message: String,
    },
}
