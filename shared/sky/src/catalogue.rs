//! The built-in catalogue of ground stations (model.md section 7).

/// A catalogue city.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct City {
    /// The catalogue's spelling.
    pub name: &'static str,
    /// Geocentric latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Height, m: the city's usual elevation above mean sea level, used as the height above
    /// the WGS84 ellipsoid by the real-orbit tools (`orbit`; the geoid's tens of metres are
    /// ignored). The paper's spherical model does not use it.
    pub height_m: f64,
}

/// The 13 cities of model.md section 7, latitude and longitude in degrees (geocentric on the
/// paper's sphere, geodetic on WGS84 for the real-orbit tools) and height in m.
pub const CITIES: [City; 13] = [
    City {
        name: "New York",
        lat_deg: 40.7128,
        lon_deg: -74.0060,
        height_m: 10.0,
    },
    City {
        name: "Montreal",
        lat_deg: 45.5017,
        lon_deg: -73.5673,
        height_m: 36.0,
    },
    City {
        name: "Port-au-Prince",
        lat_deg: 18.5944,
        lon_deg: -72.3074,
        height_m: 98.0,
    },
    City {
        name: "Puerto Montt",
        lat_deg: -41.4689,
        lon_deg: -72.9411,
        height_m: 10.0,
    },
    City {
        name: "Salt Lake City",
        lat_deg: 40.7608,
        lon_deg: -111.8910,
        height_m: 1288.0,
    },
    City {
        name: "Madrid",
        lat_deg: 40.4168,
        lon_deg: -3.7038,
        height_m: 667.0,
    },
    City {
        name: "Beijing",
        lat_deg: 39.9042,
        lon_deg: 116.4074,
        height_m: 44.0,
    },
    City {
        name: "Seattle",
        lat_deg: 47.6062,
        lon_deg: -122.3321,
        height_m: 53.0,
    },
    City {
        name: "London",
        lat_deg: 51.5074,
        lon_deg: -0.1278,
        height_m: 11.0,
    },
    City {
        name: "Rio Grande",
        lat_deg: -32.0350,
        lon_deg: -52.0986,
        height_m: 2.0,
    },
    City {
        name: "New Delhi",
        lat_deg: 28.6139,
        lon_deg: 77.2090,
        height_m: 216.0,
    },
    City {
        name: "Cape Town",
        lat_deg: -33.9249,
        lon_deg: 18.4241,
        height_m: 25.0,
    },
    City {
        name: "Sydney",
        lat_deg: -33.8688,
        lon_deg: 151.2093,
        height_m: 58.0,
    },
];

/// Folds a name for matching: lower case, letters and digits only.
fn fold(name: &str) -> String {
    name.chars()
        .filter(|c| c.is_alphanumeric())
        .flat_map(char::to_lowercase)
        .collect()
}

/// Looks a city up, ignoring case, spaces and punctuation (`new-york`, `NEW YORK`, `newyork`).
pub fn lookup(name: &str) -> Option<&'static City> {
    let key = fold(name);
    CITIES.iter().find(|c| fold(c.name) == key)
}

/// The catalogue's names, in catalogue order.
pub fn names() -> Vec<&'static str> {
    CITIES.iter().map(|c| c.name).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matching_ignores_case_and_punctuation() {
        assert_eq!(lookup("new-york").unwrap().name, "New York");
        assert_eq!(lookup("PORT AU PRINCE").unwrap().name, "Port-au-Prince");
        assert_eq!(lookup("saltlakecity").unwrap().name, "Salt Lake City");
        assert!(lookup("Atlantis").is_none());
    }
}
