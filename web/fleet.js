// brittlestar fleet page. Plain ES2020, no build step, no external resources.
//
// Polls GET /fleet/rigs every second (the rigs this daemon hears over Zenoh) and
// sends a goal with PUT /fleet/rigs/{rig}/goal, with the bearer token the live
// page keeps in localStorage. The rig's own reply is shown as it came.
'use strict';

(function () {
  const $ = (id) => document.getElementById(id);
  const TOKEN_KEY = 'brittlestar.token';
  const POLL_MS = 1000;
  const esc = (s) => String(s).replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));
  const num = (v, d) => (typeof v === 'number' && Number.isFinite(v) ? v.toFixed(d) : '—');
  const fleet = { view: null, polls: 0, error: null };
  window.brittlestarFleet = fleet; // for poking from the console

  function token() {
    try { return localStorage.getItem(TOKEN_KEY) || ''; } catch (_) { return ''; }
  }
  function headers() {
    const h = { 'content-type': 'application/json' };
    const t = token().trim();
    if (t) h.authorization = `Bearer ${t}`;
    return h;
  }

  function render(view) {
    const body = $('rigs').querySelector('tbody');
    const rows = view.rigs.map((r) => `<tr class="${r.live ? 'live' : 'gone'}">
      <td>${esc(r.rig)}${r.rig === view.this_rig ? ' <small>(this daemon)</small>' : ''}</td>
      <td>${r.live ? 'live' : 'gone'}</td><td>${esc(r.state || '—')}</td><td>${esc(r.link || '—')}</td>
      <td class="mono">${num(r.pose && r.pose.x_m, 3)}</td><td class="mono">${num(r.pose && r.pose.y_m, 3)}</td>
      <td class="mono">${num(r.pose && r.pose.theta_deg, 1)}</td><td class="mono">${r.goal_id == null ? '—' : esc(r.goal_id)}</td>
      <td class="mono">${esc(r.last_heard_ms)}</td></tr>`);
    body.innerHTML = rows.length ? rows.join('') : '<tr><td colspan="9">no rig heard yet</td></tr>';
    $('fleet-note').textContent = `gone after ${view.gone_after_ms} ms of silence`;
    const sel = $('goal-rig');
    const chosen = sel.value;
    const names = view.rigs.filter((r) => r.live).map((r) => r.rig);
    if (sel.options.length !== names.length || names.some((n, i) => sel.options[i].value !== n)) {
      sel.innerHTML = names.map((n) => `<option value="${esc(n)}">${esc(n)}</option>`).join('');
      if (names.includes(chosen)) sel.value = chosen;
    }
  }

  async function poll() {
    try {
      const res = await fetch('/fleet/rigs', { headers: headers(), cache: 'no-store' });
      const body = await res.json().catch(() => ({}));
      if (!res.ok) throw new Error(body.error || `HTTP ${res.status}`);
      fleet.view = body;
      fleet.polls += 1;
      fleet.error = null;
      render(body);
      $('fleet-conn').textContent = 'live';
      $('fleet-conn').className = 'conn conn-on';
    } catch (e) {
      fleet.error = String(e.message || e);
      $('fleet-conn').textContent = fleet.error;
      $('fleet-conn').className = 'conn conn-off';
    }
  }

  async function sendGoal(ev) {
    ev.preventDefault();
    const rig = $('goal-rig').value;
    if (!rig) { $('goal-reply').textContent = 'no live rig to send to'; return; }
    const goal = { x_m: Number($('goal-x').value), y_m: Number($('goal-y').value) };
    $('goal-reply').textContent = `sending to ${rig}…`;
    try {
      const res = await fetch(`/fleet/rigs/${encodeURIComponent(rig)}/goal`, {
        method: 'PUT', headers: headers(), body: JSON.stringify(goal),
      });
      const body = await res.json().catch(() => ({}));
      $('goal-reply').textContent = res.ok
        ? (body.ok ? `${rig}: accepted, goal ${body.goal_id} (${body.state})` : `${rig} refused (${body.status}): ${body.error}`)
        : `HTTP ${res.status}: ${body.error || ''}`;
    } catch (e) {
      $('goal-reply').textContent = String(e.message || e);
    }
  }

  const tok = $('token');
  tok.value = token();
  tok.addEventListener('change', () => {
    try { localStorage.setItem(TOKEN_KEY, tok.value.trim()); } catch (_) { /* private mode */ }
  });
  $('goal-form').addEventListener('submit', sendGoal);
  poll();
  setInterval(poll, POLL_MS);
})();
