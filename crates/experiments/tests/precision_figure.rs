//! The paper's precision figure (MODEL.md section 8): focus at (-0.25, 0),
//! a prediction error at (-0.75, 0). The reference update moves u_f toward
//! the error (negative), the exact one away from it.

use aif_agent::AgentConfig;
use aif_experiments::precision_demo::precision_figure;
use aif_filtering::Convention;

#[test]
fn reference_pulls_the_focus_to_the_error_exact_pushes_it_away() {
    let mut results = Vec::new();
    for convention in [Convention::Reference, Convention::Exact] {
        let config = AgentConfig {
            convention,
            ..AgentConfig::default()
        };
        let fig = precision_figure(&config).unwrap();
        println!(
            "precision figure ({convention}): mu_dot_u = {:.4} (error part {:.4}; paper: -0.839)",
            fig.mu_dot_u_total, fig.mu_dot_u
        );
        assert!(fig.precision.iter().all(|p| p.is_finite() && *p > 0.0));
        results.push((fig.mu_dot_u_total, fig.mu_dot_u));
    }
    assert!(
        results[0].0 < 0.0 && results[0].1 < 0.0,
        "reference pulls toward the error: {:?}",
        results[0]
    );
    assert!(
        results[1].0 > 0.0 && results[1].1 > 0.0,
        "exact pushes away from the error: {:?}",
        results[1]
    );
}
