//! `GET /compare?ids=…`: a tenant's experiments side by side — their curves overlaid on one
//! chart per metric (any stored key, picked in a form), TensorBoard's smoothing, their latest
//! evaluation paths, and their specs with the fields that differ highlighted. Plain HTML
//! forms, no script.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write;
use std::sync::Arc;

use axum::extract::{RawQuery, State};
use axum::http::HeaderMap;
use axum::response::{Html, IntoResponse, Response};

use coalition_worker::rl::config::dotted_fields;

use super::charts::{DEFAULT_KEYS, Line, metric_chart};
use super::error::ApiError;
use super::html::{esc, page, page_tenant};
use crate::error::Error;
use crate::state::AppState;
use crate::store::{ArtifactKind, Experiment};

/// Most experiments one comparison draws (the chart palette has 8 colours).
pub const MAX_RUNS: usize = 8;
/// Points per series and run (min/max down-sampling keeps spikes).
const MAX_POINTS: usize = 500;

/// What a comparison asks for.
#[derive(Debug, PartialEq)]
struct Request {
    ids: Vec<String>,
    /// Picked metric keys; empty: the defaults.
    keys: Vec<String>,
    /// TensorBoard's smoothing weight, in [0, 0.99].
    smooth: f64,
}

/// Reads `ids`, `keys` (each repeated or comma-separated) and `smooth`; other parameters
/// are ignored. Refuses, naming the parameter, what cannot be drawn.
fn parse(query: &str) -> Result<Request, Error> {
    let mut r = Request {
        ids: Vec::new(),
        keys: Vec::new(),
        smooth: 0.0,
    };
    let list = |v: &str| -> Vec<String> {
        v.split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(String::from)
            .collect()
    };
    for (k, v) in form_urlencoded::parse(query.as_bytes()) {
        match &*k {
            "ids" => r.ids.extend(list(&v)),
            "keys" => r.keys.extend(list(&v)),
            "smooth" => {
                r.smooth = v
                    .parse::<f64>()
                    .ok()
                    .filter(|s| (0.0..=0.99).contains(s))
                    .ok_or_else(|| {
                        Error::invalid(
                            "smooth",
                            format!("must be a number in [0, 0.99] (got `{v}`)"),
                        )
                    })?
            }
            _ => {}
        }
    }
    let mut seen = BTreeSet::new();
    r.ids.retain(|id| seen.insert(id.clone()));
    let mut seen = BTreeSet::new();
    r.keys.retain(|k| seen.insert(k.clone()));
    if r.ids.is_empty() || r.ids.len() > MAX_RUNS {
        return Err(Error::invalid(
            "ids",
            format!(
                "name 1 to {MAX_RUNS} experiments, comma-separated or repeated (got {})",
                r.ids.len()
            ),
        ));
    }
    Ok(r)
}

/// A spec's fields as dotted paths (`ppo.learning_rate`) and their TOML values.
fn spec_fields(spec_toml: &str) -> BTreeMap<String, String> {
    match toml::from_str::<toml::Value>(spec_toml) {
        Ok(v) => dotted_fields(&v),
        Err(e) => BTreeMap::from([("(spec)".to_string(), format!("unreadable: {e}"))]),
    }
}

/// The specs side by side: the fields that differ (marked), then the rest folded away.
fn spec_table(runs: &[Experiment]) -> String {
    let fields: Vec<BTreeMap<String, String>> =
        runs.iter().map(|e| spec_fields(&e.spec_toml)).collect();
    let names: BTreeSet<&String> = fields.iter().flat_map(|f| f.keys()).collect();
    let value = |f: &BTreeMap<String, String>, n: &str| f.get(n).cloned().unwrap_or("–".into());
    let (differ, same): (Vec<&String>, Vec<&String>) = names
        .into_iter()
        .partition(|n| fields.iter().any(|f| value(f, n) != value(&fields[0], n)));
    let head: String = runs
        .iter()
        .map(|e| format!("<th>{}</th>", esc(&e.name)))
        .collect();
    let rows = |names: &[&String], class: &str| -> String {
        let mut s = format!("<table class=\"spec\"><tr><th>field</th>{head}</tr>");
        for n in names {
            let _ = write!(s, "<tr{class}><td><code>{}</code></td>", esc(n));
            for f in &fields {
                let _ = write!(s, "<td><code>{}</code></td>", esc(&value(f, n)));
            }
            s.push_str("</tr>");
        }
        s.push_str("</table>");
        s
    };
    format!(
        "<h2>Specs</h2><p>{} of {} fields differ.</p>{}<details><summary>the {} fields that are the same</summary>{}</details>",
        differ.len(),
        differ.len() + same.len(),
        rows(&differ, " class=\"diff\""),
        same.len(),
        rows(&same, "")
    )
}

/// The form that re-draws the comparison: the runs (hidden), the smoothing slider and the
/// metric picker over every key the runs have.
fn controls(r: &Request, all_keys: &BTreeSet<String>, shown: &[String]) -> String {
    let mut s = String::from("<form method=\"get\" action=\"/compare\" class=\"controls\">");
    for id in &r.ids {
        let _ = write!(
            s,
            "<input type=\"hidden\" name=\"ids\" value=\"{}\">",
            esc(id)
        );
    }
    let _ = write!(
        s,
        "<label>smoothing <input type=\"range\" name=\"smooth\" min=\"0\" max=\"0.99\" step=\"0.01\" value=\"{:.2}\"> {:.2}</label> \
         <button>update</button><details><summary>metrics ({} of {} shown)</summary><div class=\"keys\">",
        r.smooth,
        r.smooth,
        shown.len(),
        all_keys.len()
    );
    for k in all_keys {
        let _ = write!(
            s,
            "<label><input type=\"checkbox\" name=\"keys\" value=\"{k}\"{}> {k}</label>",
            if shown.contains(k) { " checked" } else { "" },
            k = esc(k)
        );
    }
    s.push_str("</div></details></form>");
    s
}

/// `GET /compare`
pub async fn compare(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
) -> Response {
    let t = match page_tenant(&s, &headers).await {
        Ok(t) => t,
        Err(r) => return r,
    };
    let out = async {
        let r = parse(query.as_deref().unwrap_or(""))?;
        let mut runs = Vec::with_capacity(r.ids.len());
        let mut run_keys = Vec::with_capacity(r.ids.len());
        for id in &r.ids {
            let e = s.store.experiment(&t.id, id).await?;
            run_keys.push(s.store.metric_keys(&e.id).await?);
            runs.push(e);
        }
        let all_keys: BTreeSet<String> = run_keys.iter().flatten().cloned().collect();
        let shown: Vec<String> = if r.keys.is_empty() {
            DEFAULT_KEYS
                .iter()
                .filter(|k| all_keys.contains(**k))
                .map(|k| k.to_string())
                .collect()
        } else {
            let unknown: Vec<&str> = r
                .keys
                .iter()
                .filter(|k| !all_keys.contains(*k))
                .map(String::as_str)
                .collect();
            if !unknown.is_empty() {
                return Err(Error::invalid(
                    "keys",
                    format!("no series `{}` in these experiments", unknown.join("`, `")),
                ));
            }
            r.keys.clone()
        };
        // key → one line per run that has it.
        let mut lines: BTreeMap<&str, Vec<Line>> = BTreeMap::new();
        for (e, keys) in runs.iter().zip(&run_keys) {
            let mine: Vec<String> = shown.iter().filter(|k| keys.contains(k)).cloned().collect();
            if mine.is_empty() {
                continue;
            }
            for series in s.store.series_downsampled(&e.id, &mine, 0, MAX_POINTS).await? {
                let key = shown.iter().find(|k| **k == series.key).map_or("", String::as_str);
                lines.entry(key).or_default().push(Line {
                    label: format!("{} ({})", e.name, e.id),
                    points: series.points,
                });
            }
        }
        let summaries = s.store.summaries(&r.ids).await?;
        let mut body = format!("<h1>Comparing {} experiments</h1>", runs.len());
        body.push_str(
            "<table><tr><th>name</th><th>state</th><th>env steps</th><th>eval completion</th><th>id</th></tr>",
        );
        for e in &runs {
            let eval = summaries
                .get(&e.id)
                .and_then(|m| m.latest_eval.as_ref())
                .map_or("–".into(), |v| format!("{:.2}", v.completion_rate));
            let _ = write!(
                body,
                "<tr><td><a href=\"/experiments/{id}\">{}</a></td><td>{}</td><td>{}</td><td>{eval}</td><td><code>{id}</code></td></tr>",
                esc(&e.name),
                esc(&e.state),
                e.env_steps,
                id = esc(&e.id)
            );
        }
        body.push_str("</table>");
        body.push_str(&controls(&r, &all_keys, &shown));
        body.push_str("<div class=\"charts\">");
        for key in &shown {
            let l = lines.remove(key.as_str()).unwrap_or_default();
            body.push_str(&metric_chart(key, &l, r.smooth, (540.0, 300.0)));
        }
        body.push_str("</div>");
        // The runs' latest evaluation paths side by side, where they have one.
        let mut paths = String::new();
        for e in &runs {
            if s.store
                .latest_checkpoint(&e.id, ArtifactKind::EvalPlot)
                .await?
                .is_some()
            {
                let _ = write!(
                    paths,
                    "<figure style=\"margin:0\"><img src=\"/experiments/{id}/eval.svg\" alt=\"evaluation path of {name}\" style=\"max-width:520px\"><figcaption>{name}</figcaption></figure>",
                    id = esc(&e.id),
                    name = esc(&e.name)
                );
            }
        }
        if !paths.is_empty() {
            let _ = write!(
                body,
                "<h2>Latest evaluation paths</h2><div class=\"charts\">{paths}</div>"
            );
        }
        body.push_str(&spec_table(&runs));
        let live = runs.iter().any(|e| !e.state().is_terminal());
        Ok::<_, Error>((body, live))
    }
    .await;
    match out {
        // Refreshed like an experiment page while one of the runs is still going.
        Ok((body, live)) => Html(page("Compare", live, &body)).into_response(),
        Err(e) => ApiError(e).into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_keys_come_repeated_or_comma_separated_and_bad_values_name_their_parameter() {
        let r = parse("ids=exp_a%2Cexp_b&ids=exp_c&ids=exp_a&keys=charts/SPS&smooth=0.6").unwrap();
        assert_eq!(r.ids, ["exp_a", "exp_b", "exp_c"]);
        assert_eq!(r.keys, ["charts/SPS"]);
        assert_eq!(r.smooth, 0.6);
        let field = |q: &str| match parse(q) {
            Err(Error::InvalidArgument { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        assert_eq!(field(""), "ids");
        assert_eq!(field("ids=a,b,c,d,e,f,g,h,i"), "ids");
        assert_eq!(field("ids=a&smooth=1.5"), "smooth");
        assert_eq!(field("ids=a&smooth=abc"), "smooth");
    }

    #[test]
    fn specs_flatten_to_dotted_fields() {
        let f = spec_fields(
            "name = \"a\"\n[ppo]\nlearning_rate = 0.001\n[env]\ntargets = { kind = \"random\" }\n",
        );
        assert_eq!(f["ppo.learning_rate"], "0.001");
        assert_eq!(f["env.targets.kind"], "\"random\"");
        assert_eq!(f["name"], "\"a\"");
    }
}
