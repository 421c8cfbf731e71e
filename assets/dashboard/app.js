// physsplat dashboard: one page, hash routing, every shown page polls the JSON API.
// Everything the server sends is untrusted text: it goes into HTML through esc() only.
"use strict";

(() => {
  const POLL_MS = 2000;
  const CSRF = document.querySelector('meta[name="csrf"]')?.content ?? "";
  const DEBUG = new URLSearchParams(location.search).has("debug");

  // ---------------------------------------------------------------- helpers

  const ESCAPES = { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" };
  /** Text (or null) made safe for HTML content and quoted attribute values. */
  function esc(value) {
    return String(value ?? "").replace(/[&<>"']/g, (c) => ESCAPES[c]);
  }

  const $ = (selector, root = document) => root.querySelector(selector);

  /** An element from trusted markup (our own templates, escaped values only). */
  function fromHtml(html) {
    const t = document.createElement("template");
    t.innerHTML = html.trim();
    return t.content.firstElementChild;
  }

  const DASH = "—";

  /** Seconds as "1 m 20 s", "2 h 5 m", "3 d 4 h"; two units at most; `coarse` drops seconds past 10 m. */
  function duration(s, coarse = false) {
    if (s == null || !Number.isFinite(s)) return DASH;
    if (s < 0) s = 0;
    if (s < 10 && !Number.isInteger(s)) return `${s.toFixed(1)} s`;
    const n = Math.round(s);
    if (n < 60) return `${n} s`;
    const d = Math.floor(n / 86400), h = Math.floor((n % 86400) / 3600);
    const m = Math.floor((n % 3600) / 60), sec = n % 60;
    if (d > 0) return h ? `${d} d ${h} h` : `${d} d`;
    if (h > 0) return m ? `${h} h ${m} m` : `${h} h`;
    return sec && !(coarse && m >= 10) ? `${m} m ${sec} s` : `${m} m`;
  }

  /** A number with a sensible count of decimals for its size. */
  function num(x) {
    if (x == null || !Number.isFinite(x)) return DASH;
    const a = Math.abs(x);
    if (a === 0) return "0";
    if (a >= 1e6 || a < 1e-3) return x.toExponential(2);
    if (a >= 100) return String(Math.round(x));
    if (a >= 10) return x.toFixed(1).replace(/\.0$/, "");
    return x.toFixed(2).replace(/\.?0+$/, "");
  }

  const pad2 = (n) => String(n).padStart(2, "0");
  const clock = (d = new Date()) => `${pad2(d.getHours())}:${pad2(d.getMinutes())}:${pad2(d.getSeconds())}`;
  const localTime = (ms) => (ms == null ? DASH : new Date(ms).toLocaleString());

  const jobHref = (id) => `#/job/${encodeURIComponent(id)}`;
  const jobLink = (id) => `<a href="${esc(jobHref(id))}">${esc(id)}</a>`;
  const badge = (state) => `<span class="badge state-${esc(state)}">${esc(state ?? DASH)}</span>`;

  /** A function that calls `fn` once, `ms` after the last of a burst of calls. */
  function debounce(fn, ms) {
    let t = null;
    return (...args) => {
      clearTimeout(t);
      t = setTimeout(() => fn(...args), ms);
    };
  }

  function setTitle(text) {
    document.title = text ? `physsplat — ${text}` : "physsplat";
  }

  // ---------------------------------------------------------------- talking to the server

  class ApiError extends Error {
    constructor(message, status, data) {
      super(message);
      this.status = status; // 0: no answer at all
      this.data = data;
    }
  }

  /** GET (or POST with a JSON body) and parse the JSON answer; resolves to {data, text}. */
  async function api(path, { method = "GET", body } = {}) {
    const init = { method, credentials: "same-origin", cache: "no-store", headers: { Accept: "application/json" } };
    if (method !== "GET") {
      init.headers["Content-Type"] = "application/json";
      init.headers["X-Physsplat-Csrf"] = CSRF;
      init.body = JSON.stringify(body ?? {});
    }
    let res;
    try {
      res = await fetch(path, init);
    } catch (e) {
      setConnection("offline");
      throw new ApiError("server unreachable", 0, null);
    }
    const text = await res.text().catch(() => "");
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch (e) {
      data = null;
    }
    if (res.status === 401) {
      setConnection("unauthorised");
      throw new ApiError((data && data.error) || "not authorised", 401, data);
    }
    setConnection("ok");
    if (!res.ok) {
      const msg = (data && typeof data.error === "string" && data.error) || `HTTP ${res.status} ${res.statusText}`.trim();
      throw new ApiError(msg, res.status, data);
    }
    if (data === null) throw new ApiError("the server's answer is not JSON", res.status, null);
    return { data, text };
  }

  // ---------------------------------------------------------------- page furniture

  const connEl = $("#conn-status");
  const authBanner = $("#auth-banner");
  const messageEl = $("#message");

  /** The small "updated HH:MM:SS" / "server unreachable" indicator, and the 401 banner. */
  let lastOk = null; // when the server last answered
  function setConnection(kind) {
    authBanner.hidden = kind !== "unauthorised";
    connEl.classList.toggle("bad", kind !== "ok");
    if (kind === "ok") {
      lastOk = clock();
      connEl.textContent = `updated ${lastOk}`;
      connEl.title = "";
    } else {
      connEl.textContent = kind === "offline" ? "server unreachable" : "not authorised";
      connEl.title = lastOk ? `last answer at ${lastOk}` : "no answer yet";
    }
  }

  /** The status line under the nav bar: the last action's outcome. Click to dismiss. */
  function showMessage(text, kind = "ok") {
    messageEl.textContent = text;
    messageEl.className = `message ${kind}`;
    messageEl.hidden = false;
  }
  messageEl.title = "click to dismiss";
  messageEl.addEventListener("click", () => (messageEl.hidden = true));

  /** Last known queue facts, shown in the nav bar and the title. */
  const shared = { queuePath: null, counts: null };

  function noteQueue(data) {
    if (typeof data.queue === "string" && data.queue !== shared.queuePath) {
      shared.queuePath = data.queue;
      $("#queue-path").textContent = data.queue;
    }
    const counts = { queued: 0, running: 0, done: 0, failed: 0, cancelled: 0 };
    for (const j of data.jobs || []) counts[j.state] = (counts[j.state] || 0) + 1;
    shared.counts = counts;
  }

  /** "2 running, 5 queued" (and failures), for the title. */
  function countsText(c) {
    if (!c) return "";
    const parts = [];
    if (c.running) parts.push(`${c.running} running`);
    if (c.queued) parts.push(`${c.queued} queued`);
    if (c.failed) parts.push(`${c.failed} failed`);
    return parts.length ? parts.join(", ") : "idle";
  }

  // ---------------------------------------------------------------- job actions (shared)

  // Priority typed but not yet sent, by job ID: survives the table's re-renders.
  const priorityDrafts = new Map();

  /** The buttons a job row (or the job page) offers for its state. */
  function actionsHtml(j) {
    const id = esc(j.id);
    let h = "";
    if (j.state === "queued" || j.state === "running") {
      const label = j.cancel_requested ? "cancel requested; ask again" : "cancel this job";
      h += `<button type="button" class="cancel" data-id="${id}" title="${label}">Cancel</button>`;
    }
    if (j.state === "failed" || j.state === "cancelled") {
      h += `<button type="button" class="retry" data-id="${id}" title="queue it again">Retry</button>`;
    }
    if (j.state === "queued") {
      // The button comes first in the document (so ".priority" finds it); CSS shows the input first.
      h +=
        `<span class="priority-edit">` +
        `<button type="button" class="priority" data-id="${id}" title="set this priority">Set</button>` +
        `<input type="number" class="priority-input priority" data-id="${id}" value="${esc(j.priority)}" step="1" ` +
        `aria-label="priority of ${id}" title="priority (higher runs first)">` +
        `</span>`;
    }
    return h;
  }

  /** Put typed-but-unsent priorities back into inputs that a re-render replaced. */
  function restoreDrafts(root) {
    for (const [id, value] of priorityDrafts) {
      const input = root.querySelector(`input.priority-input[data-id="${CSS.escape(id)}"]`);
      if (input) input.value = value;
    }
  }

  async function runAction(button) {
    const id = button.dataset.id;
    const path = `/api/jobs/${encodeURIComponent(id)}`;
    let req;
    if (button.classList.contains("cancel")) req = { path: `${path}/cancel`, body: {} };
    else if (button.classList.contains("retry")) req = { path: `${path}/retry`, body: {} };
    else {
      const input = button.parentElement.querySelector("input.priority-input");
      const priority = Number(input?.value);
      if (!input || input.value.trim() === "" || !Number.isInteger(priority)) {
        showMessage(`${id}: the priority must be a whole number`, "error");
        return;
      }
      req = { path: `${path}/priority`, body: { priority } };
    }
    button.disabled = true;
    try {
      const { data } = await api(req.path, { method: "POST", body: req.body });
      if (req.body.priority !== undefined) priorityDrafts.delete(id);
      showMessage(data.message || `${id}: ${data.outcome || data.state || "done"}`, "ok");
    } catch (e) {
      showMessage(`${id}: ${e.message}`, "error");
    } finally {
      button.disabled = false;
      refreshNow();
    }
  }

  // One listener for every action button of every page.
  document.addEventListener("click", (ev) => {
    const button = ev.target.closest("button.cancel, button.retry, button.priority");
    if (button && button.dataset.id) runAction(button);
  });
  document.addEventListener("keydown", (ev) => {
    const input = ev.target.closest?.("input.priority-input");
    if (input && ev.key === "Enter") {
      ev.preventDefault();
      input.parentElement.querySelector("button.priority")?.click();
    }
  });
  document.addEventListener("input", (ev) => {
    const input = ev.target.closest?.("input.priority-input");
    if (input) priorityDrafts.set(input.dataset.id, input.value);
  });

  // ---------------------------------------------------------------- queue page

  const STATE_ORDER = { running: 0, queued: 1, failed: 2, cancelled: 3, done: 4 };
  const STAGE_ORDER = { simulate: 0, render: 1, encode: 2 };
  const collator = new Intl.Collator(undefined, { numeric: true, sensitivity: "base" });

  // Sortable columns: key, header, the value sorted on (null sorts last).
  const QUEUE_COLUMNS = [
    { key: "id", label: "ID", value: (j) => j.id },
    { key: "name", label: "Name", value: (j) => j.name },
    { key: "state", label: "State", value: (j) => STATE_ORDER[j.state] ?? 9 },
    { key: "stage", label: "Stage", value: (j) => STAGE_ORDER[j.stage] ?? null },
    { key: "frames", label: "Frames", value: (j) => j.progress?.rendered ?? null },
    { key: "progress", label: "Progress", value: (j) => j.progress?.percent ?? null },
    { key: "rate", label: "Rate", value: (j) => j.rate?.frames_per_s ?? null, title: "frames per second" },
    { key: "eta", label: "ETA", value: (j) => j.rate?.eta_s ?? null },
    { key: "priority", label: "Prio", value: (j) => j.priority, title: "priority: higher runs first" },
    { key: "attempts", label: "Tries", value: (j) => j.attempts, title: "failed runs of the current stage" },
    { key: "worker", label: "Worker", value: (j) => j.worker ?? null },
    { key: "age", label: "Age", value: (j) => j.age_s ?? null, title: "time since submission" },
    { key: null, label: "Actions" },
  ];
  const NCOLS = QUEUE_COLUMNS.length;

  const STATE_FILTERS = {
    all: null,
    active: (s) => s === "queued" || s === "running",
    queued: (s) => s === "queued",
    running: (s) => s === "running",
    done: (s) => s === "done",
    failed: (s) => s === "failed",
    cancelled: (s) => s === "cancelled",
  };

  function framesCell(p) {
    if (!p) return DASH;
    let h = `${esc(p.rendered ?? 0)}/${esc(p.frames ?? "?")}`;
    if (p.simulated != null) h += ` <span class="muted" title="simulated">sim ${esc(p.simulated)}</span>`;
    return h;
  }

  function progressCell(j) {
    const p = j.progress || {};
    const pct = Number.isFinite(p.percent) ? Math.max(0, Math.min(100, p.percent)) : 0;
    const tip = p.stage_percent != null ? `this stage ${num(p.stage_percent)}%` : `${num(pct)}% of the job`;
    return `<progress max="100" value="${pct}" title="${esc(tip)}"></progress><span class="pct">${num(pct)}%</span>`;
  }

  function stateCell(j) {
    let h = badge(j.state);
    if (j.last_error) h += ` <span class="tag warn" title="${esc(j.last_error)}">!</span>`;
    return h;
  }

  function jobRowHtml(j) {
    const r = j.rate || {};
    let stage = esc(j.stage ?? DASH);
    if (j.cancel_requested) {
      stage = `<span class="tag cancelling" title="stage ${esc(j.stage ?? DASH)}; cancel requested">cancelling</span>`;
    } else if (j.retry_at) {
      stage = `<span class="muted" title="retry waits until ${esc(j.retry_at)}">retry ${esc(j.retry_at)}</span>`;
    }
    return (
      `<tr data-id="${esc(j.id)}" data-state="${esc(j.state)}">` +
      `<td class="c-id">${jobLink(j.id)}</td>` +
      `<td class="c-name" title="${esc(j.spec)}">${esc(j.name)}</td>` +
      `<td class="c-state">${stateCell(j)}</td>` +
      `<td class="c-stage">${stage}</td>` +
      `<td class="c-frames num">${framesCell(j.progress)}</td>` +
      `<td class="c-progress">${progressCell(j)}</td>` +
      `<td class="c-rate num">${r.frames_per_s != null ? num(r.frames_per_s) + "/s" : DASH}</td>` +
      `<td class="c-eta num">${esc(duration(r.eta_s))}</td>` +
      `<td class="c-priority num">${esc(j.priority)}</td>` +
      `<td class="c-attempts num">${esc(j.attempts)}</td>` +
      `<td class="c-worker"${j.worker ? ` title="${esc(j.worker)}"` : ""}>${esc(j.worker ?? DASH)}</td>` +
      `<td class="c-age num" title="${esc(j.submitted)}">${esc(duration(j.age_s, true))}</td>` +
      `<td class="c-actions actions">${actionsHtml(j)}</td>` +
      `</tr>`
    );
  }

  function errorRowHtml(u) {
    return (
      `<tr class="error-row" data-id="${esc(u.id)}" data-state="error">` +
      `<td class="c-id">${esc(u.id)}</td>` +
      `<td colspan="${NCOLS - 1}" class="error-text">${badge("error")} ${esc(u.error)}</td>` +
      `</tr>`
    );
  }

  /** The one row of a table whose data could not be loaded. */
  function tableError(ncols, e) {
    const why = e.status === 0 ? "the server is unreachable" : e.status === 401 ? "not authorised" : e.message;
    return `<tr class="empty load-error"><td colspan="${ncols}">cannot load: ${esc(why)}</td></tr>`;
  }

  const QueueView = {
    name: "queue",
    el: null,
    data: null,
    text: "", // the last answer, verbatim: an unchanged answer skips all work
    sort: { key: null, dir: 1 }, // null: the server's order (oldest first)
    filter: "",
    stateFilter: "all",
    rowKeys: null, // what the table body shows now, row by row (null: nothing rendered yet)
    rowHtml: [],

    mount() {
      const heads = QUEUE_COLUMNS.map(
        (c) =>
          `<th scope="col" class="c-${c.key ?? "actions"}"${c.key ? ` data-sort="${c.key}" tabindex="0"` : ""}` +
          `${c.title ? ` title="${esc(c.title)}"` : ""}>${esc(c.label)}</th>`,
      ).join("");
      const options = Object.keys(STATE_FILTERS)
        .map((s) => `<option value="${s}">${s}</option>`)
        .join("");
      this.el = fromHtml(`
        <section class="page page-queue">
          <div class="toolbar">
            <h1>Queue</h1>
            <input type="search" id="queue-filter" placeholder="filter: id, name, worker, spec" aria-label="filter jobs">
            <label>state <select id="queue-state">${options}</select></label>
            <span id="queue-counts" class="muted"></span>
          </div>
          <table id="queue-table" class="grid">
            <thead><tr>${heads}</tr></thead>
            <tbody id="queue-body"><tr class="empty"><td colspan="${NCOLS}">loading…</td></tr></tbody>
          </table>
        </section>`);
      this.tbody = $("#queue-body", this.el);
      this.thead = $("thead", this.el);

      // Typing re-filters at once, or after a pause in the typing when the queue is long.
      const later = debounce(() => this.render(), 150);
      const onFilter = (ev) => {
        const f = ev.target.value.trim().toLowerCase();
        if (f === this.filter) return;
        this.filter = f;
        if ((this.data?.jobs?.length ?? 0) > 1000) later();
        else this.render();
      };
      const filter = $("#queue-filter", this.el);
      filter.addEventListener("input", onFilter);
      filter.addEventListener("change", onFilter);
      $("#queue-state", this.el).addEventListener("change", (ev) => {
        this.stateFilter = ev.target.value;
        this.render();
      });
      const sortBy = (th) => {
        const key = th.dataset.sort;
        this.sort = this.sort.key === key ? { key, dir: -this.sort.dir } : { key, dir: 1 };
        for (const h of this.thead.querySelectorAll("th")) {
          h.classList.remove("sort-asc", "sort-desc");
          h.removeAttribute("aria-sort");
        }
        th.classList.add(this.sort.dir > 0 ? "sort-asc" : "sort-desc");
        th.setAttribute("aria-sort", this.sort.dir > 0 ? "ascending" : "descending");
        this.render();
      };
      this.thead.addEventListener("click", (ev) => {
        const th = ev.target.closest("th[data-sort]");
        if (th) sortBy(th);
      });
      this.thead.addEventListener("keydown", (ev) => {
        const th = ev.target.closest("th[data-sort]");
        if (th && (ev.key === "Enter" || ev.key === " ")) {
          ev.preventDefault();
          sortBy(th);
        }
      });
      return this.el;
    },

    title() {
      return countsText(shared.counts);
    },

    /** Shows a failed first load in the table; true when an earlier answer stays shown instead. */
    loadFailed(e) {
      if (this.data) return true;
      this.tbody.innerHTML = tableError(NCOLS, e);
      return false;
    },

    async refresh(isCurrent) {
      const { data, text } = await api("/api/queue");
      if (!isCurrent()) return;
      if (text === this.text) return; // nothing changed at all
      this.text = text;
      this.data = data;
      noteQueue(data);
      this.render();
      setTitle(this.title());
    },

    /** The rows to show, in order, as parallel arrays of keys and HTML. */
    rows() {
      const d = this.data;
      const keys = [], html = [];
      const f = this.filter;
      const stateOk = STATE_FILTERS[this.stateFilter];
      if (!stateOk) {
        for (const u of d.unreadable || []) {
          if (f && !`${u.id}\n${u.error}`.toLowerCase().includes(f)) continue;
          keys.push("!" + u.id);
          html.push(errorRowHtml(u));
        }
      }
      let jobs = (d.jobs || []).filter(
        (j) =>
          (!stateOk || stateOk(j.state)) &&
          (!f || `${j.id}\n${j.name}\n${j.worker ?? ""}\n${j.spec}`.toLowerCase().includes(f)),
      );
      const col = this.sort.key && QUEUE_COLUMNS.find((c) => c.key === this.sort.key);
      if (col) {
        const dir = this.sort.dir;
        const decorated = jobs.map((j, i) => ({ j, i, v: col.value(j) }));
        decorated.sort((a, b) => {
          const av = a.v, bv = b.v;
          if (av == null || bv == null) {
            if (av == null && bv == null) return a.i - b.i;
            return av == null ? 1 : -1; // missing values last, both ways
          }
          const c = typeof av === "string" ? collator.compare(av, bv) : av - bv;
          return c ? c * dir : a.i - b.i;
        });
        jobs = decorated.map((x) => x.j);
      }
      for (const j of jobs) {
        keys.push(j.id);
        html.push(jobRowHtml(j));
      }
      return { keys, html, shown: jobs.length };
    },

    render() {
      if (!this.data) return;
      const t0 = performance.now();
      const { keys, html, shown } = this.rows();
      const t1 = performance.now();
      const tbody = this.tbody;

      // Remember focus inside the table (e.g. a priority being typed) across the rebuild.
      const active = document.activeElement;
      const focused = active && tbody.contains(active) && active.dataset.id ? active : null;

      let changed = 0;
      const prev = this.rowKeys;
      const sameRows = prev && keys.length && keys.length === prev.length && keys.every((k, i) => k === prev[i]);
      if (sameRows) {
        // Same rows in the same order: replace only the rows whose HTML changed.
        const diff = [];
        for (let i = 0; i < html.length; i++) if (html[i] !== this.rowHtml[i]) diff.push(i);
        changed = diff.length;
        // Row by row is cheaper until a good part of the table changed.
        if (diff.length > 200 && diff.length > html.length / 3) tbody.innerHTML = html.join("");
        else for (const i of diff) tbody.rows[i].outerHTML = html[i];
      } else {
        changed = html.length;
        tbody.innerHTML = html.length
          ? html.join("")
          : `<tr class="empty"><td colspan="${NCOLS}">${this.data.jobs?.length ? "no job matches the filter" : "the queue is empty"}</td></tr>`;
      }
      this.rowKeys = keys;
      this.rowHtml = html;

      if (changed) {
        restoreDrafts(tbody);
        if (focused && !focused.isConnected) {
          const selector = `${focused.tagName}.${focused.classList[0]}[data-id="${CSS.escape(focused.dataset.id)}"]`;
          tbody.querySelector(selector)?.focus();
        }
      }
      this.renderCounts(shown);

      const t2 = performance.now();
      const ms = t2 - t0;
      this.el.querySelector("#queue-table").dataset.renderMs = ms.toFixed(1);
      if (DEBUG) {
        // Layout happens after this task; measure it on the next frame.
        requestAnimationFrame(() =>
          console.log(
            `queue render: ${keys.length} rows, ${changed} changed, build ${(t1 - t0).toFixed(1)} ms, ` +
              `dom ${(t2 - t1).toFixed(1)} ms, to next frame ${(performance.now() - t0).toFixed(1)} ms`,
          ),
        );
      }
    },

    renderCounts(shown) {
      const d = this.data;
      const c = shared.counts || {};
      const parts = ["running", "queued", "failed", "cancelled", "done"].filter((s) => c[s]).map((s) => `${c[s]} ${s}`);
      if (d.unreadable?.length) parts.push(`${d.unreadable.length} unreadable`);
      const total = d.jobs?.length ?? 0;
      $("#queue-counts", this.el).textContent =
        `${total} job${total === 1 ? "" : "s"}${parts.length ? ": " + parts.join(", ") : ""}` +
        (shown !== total ? ` · showing ${shown}` : "");
    },
  };

  // ---------------------------------------------------------------- charts

  /**
   * A line chart as SVG markup: points [[x, y], ...], with axes, min/max labels and a title.
   * Long series are thinned to the min and max of each pixel column so spikes stay visible.
   */
  function lineChart(title, points, { xLabel = "frame", yUnit = "" } = {}) {
    const W = 460, H = 190, L = 58, R = 14, T = 26, B = 34;
    const pts = points.filter((p) => Number.isFinite(p[0]) && Number.isFinite(p[1]));
    if (!pts.length) return "";
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (const [x, y] of pts) {
      if (x < x0) x0 = x;
      if (x > x1) x1 = x;
      if (y < y0) y0 = y;
      if (y > y1) y1 = y;
    }
    const yMin = y0, yMax = y1, last = pts[pts.length - 1][1];
    if (x1 === x0) { x0 -= 1; x1 += 1; }
    if (y1 === y0) {
      // A flat series: a flat zero sits on the axis, anything else mid-height.
      const d = Math.abs(y0) || 1;
      if (y0 === 0) y1 = 1;
      else { y0 -= d * 0.5; y1 += d * 0.5; }
    }
    const sx = (x) => L + ((x - x0) / (x1 - x0)) * (W - L - R);
    const sy = (y) => T + (1 - (y - y0) / (y1 - y0)) * (H - T - B);

    // Thin to at most two points per pixel column.
    let drawn = pts;
    const columns = W - L - R;
    if (pts.length > columns * 2) {
      drawn = [];
      let col = -1, lo = null, hi = null;
      const flush = () => {
        if (lo) drawn.push(...(lo[0] <= hi[0] ? [lo, hi] : [hi, lo]));
      };
      for (const p of pts) {
        const c = Math.floor(sx(p[0]) - L);
        if (c !== col) {
          flush();
          col = c;
          lo = hi = p;
        } else {
          if (p[1] < lo[1]) lo = p;
          if (p[1] > hi[1]) hi = p;
        }
      }
      flush();
    }
    const d = drawn.map((p, i) => `${i ? "L" : "M"}${sx(p[0]).toFixed(1)},${sy(p[1]).toFixed(1)}`).join("");
    const dots =
      pts.length <= 40 ? pts.map((p) => `<circle class="chart-dot" cx="${sx(p[0]).toFixed(1)}" cy="${sy(p[1]).toFixed(1)}" r="2.2"/>`).join("") : "";
    const u = yUnit;
    const yTop = sy(yMax), yBot = sy(yMin);
    return (
      `<svg class="chart" viewBox="0 0 ${W} ${H}" role="img" aria-label="${esc(title)}">` +
      `<title>${esc(title)}: min ${esc(num(yMin))}, max ${esc(num(yMax))}, last ${esc(num(last))}${esc(u)}</title>` +
      `<text class="chart-title" x="${L}" y="16">${esc(title)}</text>` +
      `<text class="chart-note" x="${W - R}" y="16" text-anchor="end">last ${esc(num(last))}${esc(u)}</text>` +
      `<line class="chart-grid" x1="${L}" x2="${W - R}" y1="${yTop.toFixed(1)}" y2="${yTop.toFixed(1)}"/>` +
      `<line class="chart-grid" x1="${L}" x2="${W - R}" y1="${yBot.toFixed(1)}" y2="${yBot.toFixed(1)}"/>` +
      `<line class="chart-axis" x1="${L}" x2="${L}" y1="${T}" y2="${H - B}"/>` +
      `<line class="chart-axis" x1="${L}" x2="${W - R}" y1="${H - B}" y2="${H - B}"/>` +
      `<text class="chart-label" x="${L - 6}" y="${(yTop + 4).toFixed(1)}" text-anchor="end">${esc(num(yMax))}</text>` +
      (yMax !== yMin
        ? `<text class="chart-label" x="${L - 6}" y="${(yBot + 4).toFixed(1)}" text-anchor="end">${esc(num(yMin))}</text>`
        : "") +
      `<text class="chart-label" x="${L}" y="${H - B + 16}" text-anchor="start">${esc(num(pts[0][0]))}</text>` +
      `<text class="chart-label" x="${W - R}" y="${H - B + 16}" text-anchor="end">${esc(num(pts[pts.length - 1][0]))}</text>` +
      `<text class="chart-label axis-name" x="${(L + W - R) / 2}" y="${H - 6}" text-anchor="middle">${esc(xLabel)}</text>` +
      `<path class="chart-line" d="${d}"/>${dots}` +
      `</svg>`
    );
  }

  // ---------------------------------------------------------------- job page

  const RUN_OUTCOME_CLASS = { next: "done", done: "done", retry: "queued", failed: "failed", requeued: "queued", cancelled: "cancelled" };

  function outcomeBadge(outcome) {
    if (outcome == null) return DASH;
    const text = typeof outcome === "string" ? outcome : JSON.stringify(outcome);
    return `<span class="badge state-${RUN_OUTCOME_CLASS[text] || "none"}">${esc(text)}</span>`;
  }

  const JobView = {
    name: "job",
    el: null,
    id: null,
    seen: {}, // last rendered piece of each part, to skip unchanged ones
    logOpen: new Map(), // run key -> open, as the user left it
    job: null,

    mount() {
      this.el = fromHtml(`
        <section class="page page-job">
          <p class="crumbs"><a href="#/">← queue</a></p>
          <header id="job-head" class="job-head card" hidden>
            <div class="job-title">
              <h1 id="job-name"></h1>
              <span id="job-state"></span>
              <code id="job-id"></code>
            </div>
            <div class="job-progress">
              <span id="job-stage" class="stage"></span>
              <progress id="job-progress" max="100" value="0"></progress>
              <span id="job-percent" class="pct"></span>
              <span id="job-frames" class="muted"></span>
              <span id="job-rate" class="muted"></span>
            </div>
            <div id="job-actions" class="actions"></div>
          </header>
          <div id="job-error" class="error" hidden></div>
          <div id="job-body" hidden>
            <div class="job-grid">
              <section class="card">
                <h2>Latest frame</h2>
                <div id="job-thumb-box" class="media-box"></div>
              </section>
              <section class="card">
                <h2>Video</h2>
                <div id="job-video-box" class="media-box"></div>
              </section>
              <section class="card">
                <h2>Details</h2>
                <dl id="job-facts" class="facts"></dl>
              </section>
            </div>
            <section class="card">
              <h2>Stage runs</h2>
              <table id="job-runs" class="grid compact">
                <thead><tr><th>Stage</th><th>Run</th><th>Worker</th><th>Host</th><th>Started</th><th>Ended</th>
                  <th>Duration</th><th>Exit</th><th>Outcome</th></tr></thead>
                <tbody></tbody>
              </table>
              <div id="job-logs" class="logs"></div>
            </section>
            <section class="card">
              <h2>Per-frame statistics</h2>
              <p id="job-stats-error" class="muted" hidden></p>
              <div id="job-plots" class="plots"></div>
            </section>
            <section class="card">
              <h2>Resolved spec</h2>
              <pre id="job-spec" class="code"></pre>
            </section>
            <details id="job-record-details" class="card">
              <summary>Raw job record</summary>
              <pre id="job-record" class="code"></pre>
            </details>
          </div>
        </section>`);
      // Remember which logs the user opened or closed (clicks on a summary, mouse or keyboard).
      $("#job-logs", this.el).addEventListener("click", (ev) => {
        const summary = ev.target.closest("summary");
        const details = summary?.parentElement;
        if (details?.dataset.key) this.logOpen.set(details.dataset.key, !details.open);
      });
      return this.el;
    },

    /** A new job ID: forget everything shown for the previous one. */
    show(id) {
      if (id === this.id) return;
      this.id = id;
      this.seen = {};
      this.logOpen = new Map();
      this.job = null;
      this.showBody(false);
      const err = $("#job-error", this.el);
      err.hidden = false;
      err.className = "muted";
      err.textContent = `loading ${id}…`;
      for (const sel of ["#job-thumb-box", "#job-video-box", "#job-plots", "#job-logs"]) $(sel, this.el).textContent = "";
    },

    title() {
      const j = this.job;
      if (!j) return this.id;
      return `${j.name}: ${j.state}${j.state === "running" ? ` ${num(j.progress?.percent)}%` : ""}`;
    },

    async refresh(isCurrent) {
      const base = `/api/jobs/${encodeURIComponent(this.id)}`;
      const [main, stats] = await Promise.allSettled([api(base), api(`${base}/stats`)]);
      if (!isCurrent()) return;
      if (main.status === "rejected") {
        const e = main.reason;
        if (e.status === 0 && this.job) return; // keep showing the last answer
        if (e.status === 401 && this.job) return;
        this.job = null;
        this.seen = {};
        this.showBody(false);
        const err = $("#job-error", this.el);
        err.hidden = false;
        err.className = "error";
        err.textContent = e.status === 404 ? `job ${this.id}: ${e.message}` : `cannot load job ${this.id}: ${e.message}`;
        setTitle(`job ${this.id}`);
        return;
      }
      this.showBody(true);
      this.renderMain(main.value.data);
      if (stats.status === "fulfilled") this.renderStats(stats.value.text, stats.value.data);
      else if (stats.reason.status !== 0) this.renderStats(`!${stats.reason.message}`, { error: stats.reason.message });
      setTitle(this.title());
    },

    showBody(on) {
      $("#job-head", this.el).hidden = !on;
      $("#job-body", this.el).hidden = !on;
    },

    /** Whether `value` differs from what part `key` showed last (and remember it). */
    changed(key, value) {
      if (this.seen[key] === value) return false;
      this.seen[key] = value;
      return true;
    },

    renderMain(d) {
      const j = d.job;
      this.job = j;
      const el = this.el;
      const p = j.progress || {};
      const r = j.rate || {};

      $("#job-name", el).textContent = j.name;
      $("#job-id", el).textContent = j.id;
      if (this.changed("state", j.state)) $("#job-state", el).innerHTML = badge(j.state);
      $("#job-stage", el).textContent =
        (j.stage ? `stage: ${j.stage}` : "") +
        (j.cancel_requested ? " (cancel requested)" : j.retry_at ? ` (retry at ${j.retry_at})` : "");
      const pct = Number.isFinite(p.percent) ? Math.max(0, Math.min(100, p.percent)) : 0;
      const bar = $("#job-progress", el);
      bar.value = pct;
      bar.dataset.state = j.state;
      bar.title = p.stage_percent != null ? `this stage ${num(p.stage_percent)}%` : "";
      $("#job-percent", el).textContent = `${num(pct)}%`;
      $("#job-frames", el).textContent =
        `${p.rendered ?? 0}/${p.frames ?? "?"} frames rendered` + (p.simulated != null ? `, ${p.simulated} simulated` : "");
      $("#job-rate", el).textContent =
        r.frames_per_s != null ? `${num(r.frames_per_s)} frames/s` + (r.eta_s != null ? `, ETA ${duration(r.eta_s)}` : "") : "";

      // Rebuilt only when the offered actions change, so a typed priority stays put.
      if (this.changed("actions", `${j.state}|${j.priority}|${j.cancel_requested}`)) {
        const box = $("#job-actions", el);
        box.innerHTML = actionsHtml(j);
        restoreDrafts(box);
      }

      const err = $("#job-error", el);
      err.className = "error last-error";
      err.hidden = !j.last_error;
      if (j.last_error) err.textContent = j.last_error;

      if (this.changed("facts", JSON.stringify([j, d.files?.thumbnail_frame]))) this.renderFacts(j, d);
      this.renderThumbnail(d.files || {}, j);
      this.renderVideo(d.files || {});
      if (this.changed("runs", JSON.stringify(d.runs || []))) this.renderRuns(d.runs || []);

      const spec = $("#job-spec", el);
      if (this.changed("spec", d.resolved_spec ?? null)) {
        spec.textContent = d.resolved_spec ?? "the resolved spec is not available";
        spec.classList.toggle("placeholder", d.resolved_spec == null);
      }
      const record = JSON.stringify(d.record ?? null, null, 2);
      if (this.changed("record", record)) $("#job-record", el).textContent = record;
    },

    renderFacts(j, d) {
      const rows = [
        ["Submitted", j.submitted],
        ["Age", duration(j.age_s)],
        ["Updated", localTime(j.updated_ms)],
        ["Priority", j.priority],
        ["Attempts", j.attempts],
        ["Stage runs", j.runs],
        ["Worker", j.worker ?? DASH],
        ["Spec", j.spec],
        ["Output", j.output],
      ];
      if (j.retry_at) rows.splice(4, 0, ["Retry at", j.retry_at]);
      if (d.files?.thumbnail_frame != null) rows.push(["Latest frame", d.files.thumbnail_frame]);
      $("#job-facts", this.el).innerHTML = rows.map(([k, v]) => `<dt>${esc(k)}</dt><dd>${esc(v)}</dd>`).join("");
    },

    renderThumbnail(files, j) {
      const url = files.thumbnail;
      const stamp = files.thumbnail_frame ?? j.updated_ms;
      if (!this.changed("thumb", url ? `${url}|${files.thumbnail_frame}` : "")) return;
      const box = $("#job-thumb-box", this.el);
      if (!url) {
        box.innerHTML = `<p class="placeholder">no frame rendered yet</p>`;
        return;
      }
      let img = $("#job-thumbnail", box);
      if (!img) {
        box.textContent = "";
        img = document.createElement("img");
        img.id = "job-thumbnail";
        img.alt = "latest rendered frame";
        box.append(img);
        const caption = document.createElement("p");
        caption.className = "muted caption";
        box.append(caption);
      }
      img.src = `${url}${url.includes("?") ? "&" : "?"}t=${encodeURIComponent(stamp)}`;
      box.querySelector(".caption").textContent = files.thumbnail_frame != null ? `frame ${files.thumbnail_frame}` : "";
    },

    renderVideo(files) {
      if (!this.changed("video", files.video ?? "")) return;
      const box = $("#job-video-box", this.el);
      box.textContent = "";
      if (!files.video) {
        box.innerHTML = `<p class="placeholder">no video yet (made by the encode stage)</p>`;
        return;
      }
      const video = document.createElement("video");
      video.id = "job-video";
      video.controls = true;
      video.preload = "metadata";
      video.src = files.video;
      const link = document.createElement("a");
      link.href = files.video;
      link.textContent = "download";
      link.setAttribute("download", "");
      const p = document.createElement("p");
      p.className = "caption";
      p.append(link);
      box.append(video, p);
    },

    renderRuns(runs) {
      const el = this.el;
      $("#job-runs tbody", el).innerHTML = runs.length
        ? runs
            .map(
              (r) =>
                `<tr data-stage="${esc(r.stage)}" data-run="${esc(r.run)}">` +
                `<td>${esc(r.stage)}</td><td class="num">${esc(r.run)}</td><td>${esc(r.worker ?? DASH)}</td>` +
                `<td>${esc(r.host ?? DASH)}</td><td>${esc(r.started ?? DASH)}</td>` +
                `<td>${r.ended ? esc(r.ended) : `<span class="muted">running…</span>`}</td>` +
                `<td class="num">${esc(duration(r.duration_s))}</td><td>${esc(r.exit ?? DASH)}</td>` +
                `<td>${outcomeBadge(r.outcome)}</td>` +
                `</tr>`,
            )
            .join("")
        : `<tr class="empty"><td colspan="9">no stage has run yet</td></tr>`;

      // Logs, newest first; the newest open unless the user said otherwise.
      const newest = runs.length - 1;
      const logs = runs
        .map((r, i) => ({ r, i }))
        .reverse()
        .map(({ r, i }) => {
          const key = `${r.stage}-${r.run}`;
          const open = this.logOpen.has(key) ? this.logOpen.get(key) : i === newest;
          const lines = r.log_tail || [];
          return (
            `<details class="run-log" data-key="${esc(key)}"${open ? " open" : ""}>` +
            `<summary>${esc(r.stage)} #${esc(r.run)} <span class="muted">${esc(r.log ?? "")} · ` +
            `last ${lines.length} line${lines.length === 1 ? "" : "s"}</span></summary>` +
            `<pre class="log">${lines.length ? esc(lines.join("\n")) : "(no lines)"}</pre></details>`
          );
        })
        .join("");
      $("#job-logs", el).innerHTML = logs;
      for (const pre of el.querySelectorAll("#job-logs details[open] pre.log")) pre.scrollTop = pre.scrollHeight;
    },

    renderStats(text, s) {
      if (!this.changed("stats", text)) return;
      const note = $("#job-stats-error", this.el);
      note.hidden = !s.error;
      note.textContent = s.error ? `statistics unavailable: ${s.error}` : "";
      const frames = s.frames || [];
      const rates = s.rates || [];
      const charts = [];
      if (frames.length) {
        charts.push(lineChart("Substeps per frame", frames.map((f) => [f.frame, f.substeps])));
        charts.push(lineChart("Max speed per frame", frames.map((f) => [f.frame, f.max_speed])));
        charts.push(lineChart("Clamped particles per frame", frames.map((f) => [f.frame, f.clamped])));
      }
      if (rates.some((r) => Number.isFinite(r.substeps_per_s))) {
        charts.push(lineChart("Substeps per second", rates.map((r) => [r.frame, r.substeps_per_s]), { yUnit: "/s" }));
      } else if (rates.some((r) => Number.isFinite(r.frames_per_s))) {
        charts.push(lineChart("Frames per second", rates.map((r) => [r.frame, r.frames_per_s]), { yUnit: "/s" }));
      }
      $("#job-plots", this.el).innerHTML = charts.length
        ? charts.map((c) => `<figure class="plot">${c}</figure>`).join("")
        : s.error
          ? ""
          : `<p class="placeholder">no per-frame statistics yet</p>`;
    },
  };

  // ---------------------------------------------------------------- workers page

  const WorkersView = {
    name: "workers",
    el: null,
    text: "",
    html: "",
    count: "",

    mount() {
      this.el = fromHtml(`
        <section class="page page-workers">
          <div class="toolbar"><h1>Workers</h1><span id="workers-counts" class="muted"></span></div>
          <table id="workers-table" class="grid">
            <thead><tr><th>Worker</th><th>State</th><th>Host</th><th>PID</th><th>Started</th><th>Heartbeat</th>
              <th title="simulate / render slots">Slots</th><th>GPUs</th><th>Running</th></tr></thead>
            <tbody><tr class="empty"><td colspan="9">loading…</td></tr></tbody>
          </table>
        </section>`);
      return this.el;
    },

    title() {
      return this.count || "workers";
    },

    loadFailed(e) {
      if (this.text) return true;
      $("#workers-table tbody", this.el).innerHTML = tableError(9, e);
      return false;
    },

    async refresh(isCurrent) {
      const { data, text } = await api("/api/workers");
      if (!isCurrent() || text === this.text) return;
      this.text = text;
      const workers = data.workers || [];
      const rows = workers.map((w) => this.rowHtml(w));
      for (const u of data.unreadable || []) {
        rows.push(
          `<tr class="error-row" data-id="${esc(u.id)}" data-state="error"><td>${esc(u.id)}</td>` +
            `<td colspan="8" class="error-text">${badge("error")} ${esc(u.error)}</td></tr>`,
        );
      }
      const html = rows.join("") || `<tr class="empty"><td colspan="9">no worker has registered</td></tr>`;
      if (html !== this.html) {
        this.html = html;
        $("#workers-table tbody", this.el).innerHTML = html;
      }
      const live = workers.filter((w) => !w.dead && w.state !== "stopped").length;
      const dead = workers.filter((w) => w.dead).length;
      this.count = `${live} worker${live === 1 ? "" : "s"} up` + (dead ? `, ${dead} dead` : "");
      $("#workers-counts", this.el).textContent =
        `${workers.length} known, ${this.count}` + (data.unreadable?.length ? `, ${data.unreadable.length} unreadable` : "");
      setTitle(this.title());
    },

    rowHtml(w) {
      const cls = [w.dead ? "dead" : "", w.state === "stopped" ? "stopped" : ""].filter(Boolean).join(" ");
      let state = badge(w.state);
      if (w.dead) state += ` ${badge("dead")}`;
      const running = (w.running || [])
        .map(
          (r) =>
            `<li>${jobLink(r.job)} ${esc(r.stage)} #${esc(r.run)}` +
            `${r.device != null ? ` <span class="tag">GPU ${esc(r.device)}</span>` : ""}` +
            ` <span class="muted" title="started ${esc(r.started)}">lease ${esc(duration(r.lease_age_s))}</span></li>`,
        )
        .join("");
      const left = (w.left_jobs || []).length
        ? `<div class="left-jobs">left behind: ${w.left_jobs.map(jobLink).join(", ")}</div>`
        : "";
      const gpus = (w.gpus || []).length ? w.gpus.map(esc).join(", ") : w.has_gpu ? "yes" : DASH;
      return (
        `<tr data-id="${esc(w.id)}" data-state="${esc(w.state)}"${cls ? ` class="${cls}"` : ""}>` +
        `<td class="mono">${esc(w.id)}</td><td>${state}</td><td>${esc(w.host)}</td><td class="num">${esc(w.pid)}</td>` +
        `<td>${esc(w.started)}</td><td class="num${w.dead ? " bad" : ""}">${esc(duration(w.heartbeat_age_s))} ago</td>` +
        `<td class="num">${esc(w.sim_slots)} / ${esc(w.render_slots)}</td><td>${gpus}</td>` +
        `<td>${running ? `<ul class="running-list">${running}</ul>` : w.dead ? "" : `<span class="muted">idle</span>`}${left}</td>` +
        `</tr>`
      );
    },
  };

  // ---------------------------------------------------------------- notifications page

  const NotificationsView = {
    name: "notifications",
    el: null,
    text: "",
    open: new Set(), // keys of the log tails the user opened

    mount() {
      this.el = fromHtml(`
        <section class="page page-notifications">
          <div class="toolbar"><h1>Notifications</h1><span id="notifications-counts" class="muted"></span></div>
          <table id="notifications-table" class="grid">
            <thead><tr><th>Job</th><th>Name</th><th>State</th><th>Command</th><th>Worker</th><th>Started</th>
              <th>Ended</th><th>Exit</th><th>Log tail</th></tr></thead>
            <tbody><tr class="empty"><td colspan="9">loading…</td></tr></tbody>
          </table>
        </section>`);
      $("tbody", this.el).addEventListener("click", (ev) => {
        const details = ev.target.closest("summary")?.parentElement;
        if (details?.dataset.key) {
          if (details.open) this.open.delete(details.dataset.key);
          else this.open.add(details.dataset.key);
        }
      });
      return this.el;
    },

    title() {
      return "notifications";
    },

    loadFailed(e) {
      if (this.text) return true;
      $("#notifications-table tbody", this.el).innerHTML = tableError(9, e);
      return false;
    },

    async refresh(isCurrent) {
      const { data, text } = await api("/api/notifications");
      if (!isCurrent() || text === this.text) return;
      this.text = text;
      const list = data.notifications || [];
      const rows = list.map((n) => {
        const key = `${n.job}|${n.started}`;
        const tail = n.log_tail || [];
        const exit = n.timed_out ? `${badge("failed")} timed out` : esc(n.exit ?? (n.ended ? DASH : "running…"));
        const failedExit = n.timed_out || (n.exit && n.exit !== "exit 0");
        return (
          `<tr data-id="${esc(n.job)}" data-state="${esc(n.state)}"${failedExit ? ` class="notify-failed"` : ""}>` +
          `<td>${jobLink(n.job)}</td><td>${esc(n.name)}</td><td>${badge(n.state)}</td>` +
          `<td><code>${esc(n.command)}</code></td><td>${esc(n.worker ?? DASH)}</td><td>${esc(n.started)}</td>` +
          `<td>${esc(n.ended ?? DASH)}</td><td>${exit}</td>` +
          `<td>${tail.length ? `<details data-key="${esc(key)}"${this.open.has(key) ? " open" : ""}><summary>${tail.length} line${tail.length === 1 ? "" : "s"}</summary><pre class="log">${esc(tail.join("\n"))}</pre></details>` : `<span class="muted">empty</span>`}</td>` +
          `</tr>`
        );
      });
      for (const name of data.unreadable || []) {
        rows.push(
          `<tr class="error-row" data-id="${esc(name)}" data-state="error"><td colspan="9" class="error-text">` +
            `${badge("error")} cannot read ${esc(name)}</td></tr>`,
        );
      }
      $("#notifications-table tbody", this.el).innerHTML =
        rows.join("") || `<tr class="empty"><td colspan="9">no notification has run</td></tr>`;
      $("#notifications-counts", this.el).textContent =
        `${list.length} notification${list.length === 1 ? "" : "s"}` +
        (data.unreadable?.length ? `, ${data.unreadable.length} unreadable` : "");
    },
  };

  // ---------------------------------------------------------------- submit page

  const SubmitView = {
    name: "submit",
    el: null,

    mount() {
      this.el = fromHtml(`
        <section class="page page-submit">
          <div class="toolbar"><h1>Submit a job</h1></div>
          <form id="submit-form" class="submit-form" novalidate>
            <div class="submit-main">
              <label for="submit-toml">Job spec (TOML)</label>
              <textarea id="submit-toml" name="toml" spellcheck="false" autocomplete="off" wrap="off"
                placeholder="[job]&#10;name = &quot;jelly&quot;&#10;..."></textarea>
              <div class="under-editor"><span id="submit-cursor" class="muted">line 1, column 1</span></div>
              <div id="submit-result" class="result" hidden></div>
              <div id="submit-errors" class="errors" hidden></div>
            </div>
            <div class="submit-side">
              <label for="submit-file">Load a spec file</label>
              <input type="file" id="submit-file" accept=".toml,text/plain,application/toml">
              <label for="submit-name">File name</label>
              <input id="submit-name" name="file_name" value="job.toml" autocomplete="off">
              <label for="submit-set">Overrides <span class="muted">(key.path=value, one a line)</span></label>
              <textarea id="submit-set" name="set" rows="6" spellcheck="false" wrap="off"
                placeholder="output.frames=24&#10;simulation.substep_dt=1e-4"></textarea>
              <label class="check"><input type="checkbox" id="submit-preview" name="preview">
                Preview <span class="muted">(a quick, small version: at most 24 frames, half size)</span></label>
              <label for="submit-priority">Priority <span class="muted">(higher runs first)</span></label>
              <input type="number" id="submit-priority" name="priority" value="0" step="1">
              <button type="submit" id="submit-button" class="primary">Submit</button>
              <p class="muted hint">Ctrl+Enter in the editor submits too.</p>
            </div>
          </form>
        </section>`);
      const el = this.el;
      const toml = $("#submit-toml", el);
      $("#submit-form", el).addEventListener("submit", (ev) => {
        ev.preventDefault();
        this.submit();
      });
      toml.addEventListener("keydown", (ev) => {
        if (ev.key === "Enter" && (ev.ctrlKey || ev.metaKey)) {
          ev.preventDefault();
          this.submit();
        }
      });
      const cursor = () => {
        const before = toml.value.slice(0, toml.selectionStart);
        const line = before.split("\n").length;
        const column = before.length - before.lastIndexOf("\n");
        $("#submit-cursor", el).textContent = `line ${line}, column ${column}`;
      };
      for (const type of ["keyup", "click", "select", "input", "focus"]) toml.addEventListener(type, cursor);

      $("#submit-file", el).addEventListener("change", async (ev) => {
        const file = ev.target.files?.[0];
        if (!file) return;
        try {
          toml.value = await file.text();
          $("#submit-name", el).value = file.name;
          cursor();
        } catch (e) {
          showMessage(`cannot read ${file.name}: ${e.message}`, "error");
        }
      });
      // Clicking an error jumps to its line in the editor.
      $("#submit-errors", el).addEventListener("click", (ev) => {
        const item = ev.target.closest("[data-line]");
        if (item) this.selectLine(Number(item.dataset.line), Number(item.dataset.column) || 1);
      });
      $("#submit-errors", el).addEventListener("keydown", (ev) => {
        const item = ev.target.closest("[data-line]");
        if (item && (ev.key === "Enter" || ev.key === " ")) {
          ev.preventDefault();
          this.selectLine(Number(item.dataset.line), Number(item.dataset.column) || 1);
        }
      });
      return el;
    },

    title() {
      return "submit";
    },

    /** Select line `line` (1-based) of the spec editor and scroll it into view. */
    selectLine(line, column) {
      const toml = $("#submit-toml", this.el);
      const lines = toml.value.split("\n");
      const n = Math.max(1, Math.min(line, lines.length));
      let start = 0;
      for (let i = 0; i < n - 1; i++) start += lines[i].length + 1;
      const end = start + lines[n - 1].length;
      toml.focus();
      toml.setSelectionRange(start, end);
      const lineHeight = parseFloat(getComputedStyle(toml).lineHeight) || 18;
      toml.scrollTop = Math.max(0, (n - 3) * lineHeight);
      toml.dispatchEvent(new Event("select"));
      for (const item of this.el.querySelectorAll("#submit-errors [data-line]")) {
        item.classList.toggle("current", Number(item.dataset.line) === line && Number(item.dataset.column || 1) === column);
      }
      toml.classList.add("jumped");
      setTimeout(() => toml.classList.remove("jumped"), 600);
    },

    async submit() {
      const el = this.el;
      const result = $("#submit-result", el);
      const errors = $("#submit-errors", el);
      const button = $("#submit-button", el);
      const priorityText = $("#submit-priority", el).value.trim();
      const priority = priorityText === "" ? 0 : Number(priorityText);
      if (!Number.isInteger(priority)) {
        this.showErrors([{ text: "the priority must be a whole number" }], "cannot submit");
        return;
      }
      const body = {
        toml: $("#submit-toml", el).value,
        file_name: $("#submit-name", el).value.trim() || "job.toml",
        set: $("#submit-set", el)
          .value.split("\n")
          .map((s) => s.trim())
          .filter((s) => s && !s.startsWith("#")),
        preview: $("#submit-preview", el).checked,
        priority,
      };
      button.disabled = true;
      result.hidden = true;
      errors.hidden = true;
      try {
        const { data } = await api("/api/submit", { method: "POST", body });
        const ids = data.ids || [];
        result.innerHTML =
          `<p class="ok">${esc(data.message || `submitted ${ids.length} job${ids.length === 1 ? "" : "s"}`)}</p>` +
          (ids.length ? `<ul id="submit-ids">${ids.map((id) => `<li>${jobLink(id)}</li>`).join("")}</ul>` : "") +
          (data.spec ? `<p class="muted">spec saved as <code>${esc(data.spec)}</code></p>` : "");
        result.hidden = false;
        showMessage(data.message || "submitted", "ok");
      } catch (e) {
        // A 422 lists the spec's errors; any other failure is one message, shown the same way.
        if (Array.isArray(e.data?.errors) && e.data.errors.length) this.showErrors(e.data.errors, e.message);
        else this.showErrors([{ text: e.message }], e.status ? `the server refused it (HTTP ${e.status})` : "cannot submit");
      } finally {
        button.disabled = false;
      }
    },

    /** Each error as a <pre> of its text; those with a line jump there when clicked. */
    showErrors(list, headline) {
      const box = $("#submit-errors", this.el);
      const items = list.map((x) => {
        const where = x.line != null ? ` data-line="${esc(x.line)}" data-column="${esc(x.column ?? 1)}" tabindex="0" title="show line ${esc(x.line)}"` : "";
        const text = x.text || x.message || String(x);
        const loc = x.line != null ? `<span class="where">line ${esc(x.line)}${x.column != null ? `, column ${esc(x.column)}` : ""}</span>` : "";
        return `<li class="submit-error${x.line != null ? " jump" : ""}"${where}>${loc}<pre>${esc(text)}</pre></li>`;
      });
      box.innerHTML =
        `<p class="error headline">${esc(headline || "the spec has errors")}</p>` +
        (items.length ? `<ul class="error-list">${items.join("")}</ul>` : "");
      box.hidden = false;
      const first = list.find((x) => x.line != null);
      if (first) this.selectLine(Number(first.line), Number(first.column) || 1);
      box.scrollIntoView({ block: "nearest" });
    },
  };

  // ---------------------------------------------------------------- routing and polling

  const VIEWS = { queue: QueueView, job: JobView, workers: WorkersView, notifications: NotificationsView, submit: SubmitView };
  const app = $("#app");
  const scrolls = new Map(); // route -> window scroll position when the user left it
  let current = null; // { view, key }
  let timer = null;
  let generation = 0; // answers for an older generation are dropped

  function parseRoute() {
    const parts = location.hash.replace(/^#\/?/, "").split("/");
    const [name, ...rest] = parts;
    if (!name) return { name: "queue" };
    if (name === "job" && rest.length) {
      const raw = rest.join("/");
      let id = raw;
      try {
        id = decodeURIComponent(raw);
      } catch (e) {
        /* a malformed escape: use it as written */
      }
      return { name: "job", param: id };
    }
    if (VIEWS[name] && name !== "job") return { name };
    return { name: "missing" };
  }

  function route() {
    const r = parseRoute();
    const key = r.name === "job" ? `job/${r.param}` : r.name;
    if (current) scrolls.set(current.key, window.scrollY);
    for (const a of document.querySelectorAll("#nav a[data-route]")) {
      const on = a.dataset.route === r.name;
      a.classList.toggle("active", on);
      if (on) a.setAttribute("aria-current", "page");
      else a.removeAttribute("aria-current");
    }
    for (const v of Object.values(VIEWS)) if (v.el) v.el.hidden = true;
    $("#not-found", app)?.remove();
    if (r.name === "missing") {
      current = null;
      clearTimeout(timer);
      app.append(fromHtml(`<section id="not-found" class="page"><h1>No such page</h1><p><a href="#/">back to the queue</a></p></section>`));
      setTitle("no such page");
      return;
    }
    const view = VIEWS[r.name];
    if (!view.el) app.append(view.mount());
    view.el.hidden = false;
    if (view.show) view.show(r.param);
    current = { view, key };
    setTitle(view.title());
    window.scrollTo(0, scrolls.get(key) || 0);
    if (!shared.queuePath && r.name !== "queue") loadQueueFacts();
    refreshNow();
  }

  /** The nav bar's queue folder and the title's counts, when the queue page is not the first. */
  async function loadQueueFacts() {
    try {
      const { data } = await api("/api/queue");
      noteQueue(data);
    } catch (e) {
      /* the indicator says it */
    }
  }

  /** Refresh the shown page now, then every POLL_MS while it stays shown and the tab visible. */
  function refreshNow() {
    clearTimeout(timer);
    const gen = ++generation;
    const view = current?.view;
    if (!view?.refresh) return; // the submit page has nothing to poll
    if (document.hidden) return; // resumed by visibilitychange
    const isCurrent = () => gen === generation;
    view
      .refresh(isCurrent)
      .catch((e) => {
        if (!(e instanceof ApiError)) console.error(e);
        else if (isCurrent()) {
          // A page never loaded says why in its table; one already shown keeps its last answer,
          // with the server's error (not the indicator's business) in the status line.
          const shown = view.loadFailed ? view.loadFailed(e) : true;
          if (shown && e.status >= 400 && e.status !== 401) showMessage(`${view.name}: ${e.message}`, "error");
        }
      })
      .finally(() => {
        if (isCurrent()) timer = setTimeout(refreshNow, POLL_MS);
      });
  }

  document.addEventListener("visibilitychange", () => {
    if (!document.hidden) refreshNow();
  });
  window.addEventListener("hashchange", route);
  if ("scrollRestoration" in history) history.scrollRestoration = "manual";
  route();
})();
