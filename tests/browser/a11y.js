// Accessibility audit run in the page by the browser tests (page.evaluate): returns a list of violations.
//  - every visible control has an accessible name (WCAG 4.1.2, 1.3.1, 2.4.6);
//  - every visible text meets WCAG 2.1 AA contrast: 4.5:1, large text (>= 24 px, or >= 18.66 px bold) 3:1 (1.4.3);
//    disabled controls are exempt, as WCAG exempts inactive components;
//  - no duplicate ids (4.1.1 in WCAG 2.1).
() => {
  const out = [];
  const visible = (el) => {
    if (!el.getClientRects().length) return false;
    for (let e = el; e && e.nodeType === 1; e = e.parentElement) {
      const cs = getComputedStyle(e);
      if (cs.visibility === "hidden" || cs.display === "none" || Number(cs.opacity) === 0) return false;
    }
    return true;
  };
  const text = (el) => (el ? el.textContent.replace(/\s+/g, " ").trim() : "");
  const describe = (el) => `${el.tagName.toLowerCase()}${el.id ? "#" + el.id : ""}${el.className && typeof el.className === "string" ? "." + el.className.trim().split(/\s+/).join(".") : ""}`;

  function accessibleName(el) {
    const by = el.getAttribute("aria-labelledby");
    if (by) return by.split(/\s+/).map((id) => text(document.getElementById(id))).join(" ").trim();
    const al = el.getAttribute("aria-label");
    if (al && al.trim()) return al.trim();
    if (el.matches("input, select, textarea, meter, progress")) {
      if (el.id) {
        const lab = document.querySelector(`label[for="${CSS.escape(el.id)}"]`);
        if (lab && text(lab)) return text(lab);
      }
      const wrap = el.closest("label");
      if (wrap && text(wrap)) return text(wrap);
      if (el.type === "submit" || el.type === "button") return el.value;
      return el.getAttribute("title") || "";
    }
    if (el.tagName === "IFRAME") return el.getAttribute("title") || "";
    const t = text(el) || Array.from(el.querySelectorAll("img[alt]")).map((i) => i.alt).join(" ");
    return t || el.getAttribute("title") || "";
  }

  const controls = document.querySelectorAll("button, a[href], input:not([type=hidden]), select, textarea, [role=button], [role=checkbox], iframe, summary");
  for (const el of controls) {
    if (!visible(el)) continue;
    if (!accessibleName(el)) out.push(`no accessible name: ${describe(el)}`);
  }

  const ids = new Map();
  for (const el of document.querySelectorAll("[id]")) ids.set(el.id, (ids.get(el.id) || 0) + 1);
  for (const [id, n] of ids) if (n > 1) out.push(`duplicate id "${id}" (${n}x)`);

  const parse = (c) => {
    const m = c.match(/rgba?\(([^)]+)\)/);
    if (!m) return null;
    const p = m[1].split(/[ ,/]+/).filter(Boolean).map(Number);
    return { r: p[0], g: p[1], b: p[2], a: p.length > 3 ? p[3] : 1 };
  };
  const over = (top, under) => ({ r: top.r * top.a + under.r * (1 - top.a), g: top.g * top.a + under.g * (1 - top.a),
    b: top.b * top.a + under.b * (1 - top.a), a: 1 });
  const lum = (c) => {
    const f = (v) => { v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; };
    return 0.2126 * f(c.r) + 0.7152 * f(c.g) + 0.0722 * f(c.b);
  };
  function background(el) {
    const layers = [];
    for (let e = el; e; e = e.parentElement) {
      const cs = getComputedStyle(e);
      if (cs.backgroundImage && cs.backgroundImage !== "none") return null; // gradients/images: not measured
      const c = parse(cs.backgroundColor);
      if (c && c.a > 0) {
        layers.push(c);
        if (c.a >= 1) break;
      }
    }
    let bg = { r: 255, g: 255, b: 255, a: 1 };
    for (let i = layers.length - 1; i >= 0; i -= 1) bg = over(layers[i], bg);
    return bg;
  }
  const seen = new Set();
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  for (let n = walker.nextNode(); n; n = walker.nextNode()) {
    if (!n.textContent.trim()) continue;
    const el = n.parentElement;
    if (!el || seen.has(el)) continue;
    seen.add(el);
    if (el.closest("script, style, noscript, option, [disabled], .sr-only, svg") || !visible(el)) continue;
    const cs = getComputedStyle(el);
    const fg = parse(cs.color);
    const bg = background(el);
    if (!fg || !bg) continue;
    const fgc = over(fg, bg);
    const L1 = lum(fgc);
    const L2 = lum(bg);
    const ratio = (Math.max(L1, L2) + 0.05) / (Math.min(L1, L2) + 0.05);
    const size = parseFloat(cs.fontSize);
    const bold = Number(cs.fontWeight) >= 700;
    const need = size >= 24 || (size >= 18.66 && bold) ? 3 : 4.5;
    if (ratio + 1e-6 < need) out.push(`contrast ${ratio.toFixed(2)} < ${need} for "${text(el).slice(0, 40)}" (${describe(el)}, ${cs.color} on rgb(${Math.round(bg.r)},${Math.round(bg.g)},${Math.round(bg.b)}))`);
  }
  return out;
}
