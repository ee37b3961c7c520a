//! The report's inline markup: the few pieces of TeX and markdown its sentences use, so the
//! typesetter can set them and the markdown can render them.
//!
//! - `^{…}` and `_{…}`: a superscript or subscript (`e^{−2b²}`, `M_{max}`); unbraced, `^` takes one
//!   letter or digit (`η/2^k`) and `_` the run of letters and digits after a one-letter base
//!   (`P_ex(M)`, `C_s`), so identifiers such as `monte_carlo` are left alone;
//! - `` `…` ``: code, set literally (no markup inside) and without its backticks in the PDF.

/// How a run of text is set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Script {
    /// Body text.
    Normal,
    /// Raised and smaller.
    Super,
    /// Lowered and smaller.
    Sub,
    /// Code: set literally.
    Code,
}

/// A run of text with one setting.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Run {
    /// The characters.
    pub text: String,
    /// How they are set.
    pub script: Script,
}

fn push(runs: &mut Vec<Run>, text: &str, script: Script) {
    if text.is_empty() {
        return;
    }
    match runs.last_mut() {
        Some(last) if last.script == script => last.text.push_str(text),
        _ => runs.push(Run {
            text: text.to_string(),
            script,
        }),
    }
}

/// The braced group starting at `chars[at] == '{'`: its content and the index after its `}`, or
/// `None` when it is not closed.
fn braced(chars: &[char], at: usize) -> Option<(String, usize)> {
    let mut depth = 0usize;
    for (i, &c) in chars.iter().enumerate().skip(at) {
        match c {
            '{' => depth += 1,
            '}' => {
                depth -= 1;
                if depth == 0 {
                    return Some((chars[at + 1..i].iter().collect(), i + 1));
                }
            }
            _ => {}
        }
    }
    None
}

/// Splits `text` into runs.
pub fn runs(text: &str) -> Vec<Run> {
    let chars: Vec<char> = text.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    let mut normal = String::new();
    let flush = |out: &mut Vec<Run>, normal: &mut String| {
        push(out, normal, Script::Normal);
        normal.clear();
    };
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        match c {
            '`' => {
                if let Some(end) = chars[i + 1..].iter().position(|&d| d == '`') {
                    flush(&mut out, &mut normal);
                    let code: String = chars[i + 1..i + 1 + end].iter().collect();
                    push(&mut out, &code, Script::Code);
                    i += end + 2;
                    continue;
                }
            }
            '^' | '_' => {
                let script = if c == '^' { Script::Super } else { Script::Sub };
                if next == Some('{') {
                    if let Some((inner, after)) = braced(&chars, i + 1) {
                        flush(&mut out, &mut normal);
                        push(&mut out, &inner, script);
                        i = after;
                        continue;
                    }
                } else if c == '^' && next.is_some_and(char::is_alphanumeric) {
                    flush(&mut out, &mut normal);
                    push(&mut out, &next.unwrap_or_default().to_string(), script);
                    i += 2;
                    continue;
                } else if c == '_' && next.is_some_and(char::is_alphanumeric) && i > 0 {
                    let base_is_letter = chars[i - 1].is_alphabetic();
                    let base_alone = i < 2 || !chars[i - 2].is_alphanumeric();
                    if base_is_letter && base_alone {
                        let len = chars[i + 1..]
                            .iter()
                            .take_while(|d| d.is_alphanumeric())
                            .count();
                        let after = chars.get(i + 1 + len).copied();
                        let then = chars.get(i + 2 + len).copied();
                        // `P_ex` or `M_max.` but not `a_b_c` or the file name `x_y.toml`.
                        let identifier = after == Some('_')
                            || (after == Some('.') && then.is_some_and(char::is_alphanumeric));
                        if !identifier {
                            flush(&mut out, &mut normal);
                            let sub: String = chars[i + 1..i + 1 + len].iter().collect();
                            push(&mut out, &sub, script);
                            i += 1 + len;
                            continue;
                        }
                    }
                }
            }
            _ => {}
        }
        normal.push(c);
        i += 1;
    }
    flush(&mut out, &mut normal);
    out
}

/// The text without markup: scripts set inline, code without backticks (for PDF bookmarks).
pub fn plain(text: &str) -> String {
    runs(text).into_iter().map(|r| r.text).collect()
}

/// The markdown of `text`: scripts as `<sup>`/`<sub>`, code kept in backticks.
pub fn to_markdown(text: &str) -> String {
    let mut out = String::new();
    for r in runs(text) {
        match r.script {
            Script::Normal => out.push_str(&r.text),
            Script::Super => out.push_str(&format!("<sup>{}</sup>", r.text)),
            Script::Sub => out.push_str(&format!("<sub>{}</sub>", r.text)),
            Script::Code => out.push_str(&format!("`{}`", r.text)),
        }
    }
    out
}

/// An integer in Unicode superscript digits (`−3` → `⁻³`).
pub fn superscript(n: i32) -> String {
    n.to_string()
        .chars()
        .map(|c| match c {
            '-' => '⁻',
            '0' => '⁰',
            '1' => '¹',
            '2' => '²',
            '3' => '³',
            '4' => '⁴',
            '5' => '⁵',
            '6' => '⁶',
            '7' => '⁷',
            '8' => '⁸',
            _ => '⁹',
        })
        .collect()
}

/// `v` in scientific notation as a reader writes it: `7.4250·10⁻¹` for `{:.4e}`'s `7.4250e-1`
/// (`digits` after the point), `0` for zero, the plain number for a non-finite value.
pub fn scientific(v: f64, digits: usize) -> String {
    let e = format!("{v:.digits$e}");
    match e.split_once('e') {
        Some((mantissa, exponent)) if v != 0.0 && v.is_finite() => {
            let n: i32 = exponent.parse().unwrap_or(0);
            if n == 0 {
                mantissa.to_string()
            } else {
                format!("{mantissa}·10{}", superscript(n))
            }
        }
        _ => format!("{v}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn show(text: &str) -> String {
        runs(text)
            .iter()
            .map(|r| match r.script {
                Script::Normal => r.text.clone(),
                Script::Super => format!("[^{}]", r.text),
                Script::Sub => format!("[_{}]", r.text),
                Script::Code => format!("[`{}]", r.text),
            })
            .collect()
    }

    #[test]
    fn scripts_and_code() {
        assert_eq!(show("2e^{−2b²}"), "2e[^−2b²]");
        assert_eq!(show("2M e^{−cM} and η/2^k"), "2M e[^−cM] and η/2[^k]");
        assert_eq!(
            show("P_ex(M) ≤ C_s, M_max = 4"),
            "P[_ex](M) ≤ C[_s], M[_max] = 4"
        );
        assert_eq!(show("x^{a^{b}}"), "x[^a^{b}]");
        assert_eq!(
            show("monte_carlo/tests and `g2sd_x --a_b`"),
            "monte_carlo/tests and [`g2sd_x --a_b]"
        );
        // Unclosed markup stays literal.
        assert_eq!(show("a^{b and `c"), "a^{b and `c");
        assert_eq!(plain("Q(a√M)^M"), "Q(a√M)M");
        assert_eq!(
            to_markdown("e^{−cM}, P_ex"),
            "e<sup>−cM</sup>, P<sub>ex</sub>"
        );
    }
}
