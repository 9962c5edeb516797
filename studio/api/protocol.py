"""The API's wire protocol, written down once: ``DESCRIPTION`` below is the only description of
what the websockets send and take. It is served as the OpenAPI description (``info.description``
of /openapi.json), and the handlers (``teacher_socket``, ``browser_socket``), the checks
(``validation``), README.md and docs/design.md point here. The limits it quotes are the
constants beside it; a change to the protocol changes this text in the same commit.
"""

from __future__ import annotations

import re

from studio.runtime.feedback import ANSWER_WINDOW  # the sessions check it; the protocol states it

CLIENT_ID = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")  # ?client=NAME on both websockets
MAX_BROWSER_MESSAGE = 4096  # characters
MAX_TEACHER_MESSAGE = 65_536  # characters
MAX_BODY = 65_536  # bytes of an HTTP request body (the study's answers)
WS_MAX_BYTES = 4 << 20  # a frame the websocket itself takes; larger ones close it (1009), smaller ones get an error reply
OUTBOX = 256  # messages queued for a teacher that reads slowly; beyond that its oldest are dropped

# close codes
POLICY_VIOLATION = 1008  # a bad query parameter (a refused Host, Origin or key never completes the handshake)
SERVICE_RESTART = 1012  # the session a teacher joined was replaced: reconnect
TRY_AGAIN_LATER = 1013  # no session is running (a study between its teaching phases)

DESCRIPTION = f"""Status of the teaching studio (`GET /api/status`), its recorded sessions (read-only), the user
study, and two websockets, which OpenAPI cannot list, so their messages are described here.

**Access** (docs/security.md). A Host header that is not one of the server's names gets 400; a request or websocket
whose Origin is not the studio's page (or an `--allow-origin`) gets 403. `/ws/browser`, `/ws/frames` and any request
with an Origin present the page's key (`?token=KEY`, the key in the page's address); a request without an Origin needs
nothing more. With `studio serve --token`, every request and websocket presents the token (`Authorization: Bearer TOKEN`
or `?token=TOKEN`), which is then the page's key too. A refused request or handshake gets the status (401 for a missing
or wrong key or token) and a plain-text reason.

**Both websockets** carry JSON objects in text frames, both ways. A frame the server cannot use (binary, too long,
not JSON, `NaN` or `Infinity`, not an object, an unknown `type`, a missing or wrong field) gets
`{{"type": "error", "message": "..."}}` and changes nothing; the connection stays open. What the websocket itself
refuses closes it: a frame over {WS_MAX_BYTES >> 20} MiB (code 1009), a text frame that is not UTF-8 (code 1007). A bad query parameter gets an `error` and close code {POLICY_VIOLATION};
with no session running (a study between its teaching phases) an `error` and close code {TRY_AGAIN_LATER}: try again
shortly. `client=NAME`: 1-64 of `A-Z a-z 0-9 _ . : -`.

**`WS /ws/teacher?client=NAME[&obs=png][&token=TOKEN]`**: a scripted teacher (`studio teach` is one).

Server -> teacher:
- `hello`, once: `client` (the id the session records), `session`, `env`, `method`, `action_dim`, `clock`
  (`realtime` or `lockstep`), `episode_steps`, `step`, `seed`, `steps`, and `state`: whether the true state is sent
  (only with `studio serve --allow-scripted-teacher`).
- `episode` at each episode start (`context`: what a remote oracle needs once per episode, e.g. CarRacing's
  track; scripted sessions only).
- `step` every step: `step`, `episode`, `t`, `agent_action` (in [-1, 1]), `evaluating`; `state` for scripted
  sessions; `obs_png`, a base64 PNG of the 64x64 input, with `obs=png`; with stages, `taught` (one bool per action
  dimension: the ones this stage teaches, the only ones to correct) and `stage_start` (the step the stage began
  after: `studio teach`'s feedback probability decays from there).
- `evaluation` (lockstep: returns on the fixed evaluation seeds), `end`, and `error` (`message`, and `step`:
  the session's latest step).

A teacher that reads slowly loses its oldest messages (beyond {OUTBOX} queued), never the session its pace. When a new
session replaces the one a teacher joined, the server closes with code {SERVICE_RESTART}: reconnect.

Teacher -> server, answering a step (at most {MAX_TEACHER_MESSAGE} characters):
- `{{"type": "feedback", "step": N, "h": [-1|0|1, ...]}}` (D-COACH),
- `{{"type": "action", "step": N, "action": [...]}}` (HG-DAgger, DAgger; values in [-1, 1]),
- `{{"type": "none", "step": N}}`: no correction.

`h` and `action` hold one value per action dimension. Optional: `"t"`, the client's time (ms since the epoch), and
`"erred": true`, which marks an answer as one of a simulated teacher's deliberate mistakes (`studio teach
--error-prob`); the session records it as the step's `teacher_erred`. With `--clock lockstep` each step waits
for one answer to it (up to `--answer-timeout`); in real time an answer for one of the last {ANSWER_WINDOW} steps announced
applies to the next step decided. An answer for a past, future or already answered step gets an `error` too.

**`WS /ws/browser?client=TAB&token=KEY`**: the page's keys and buttons (`studio/web_assets/studio.js`).

Browser -> server (at most {MAX_BROWSER_MESSAGE} characters): `{{"type": "press"|"release", "control": KEY, "source":
"keyboard"|"button", "t": <event time, ms since the epoch>}}`; `source` defaults to `keyboard`, `t` may be absent.
Server -> browser: `{{"type": "controls", "keys": {{KEY: label}}, "buttons": {{label: KEY}}, "method": ...}}` on
connecting and again whenever a new session changes them, and `error`. A held key gives feedback every step until
its release; a closed connection releases everything that tab held. `{{"type": "undo"}}` (the page's Backspace and
its Undo button) takes back the corrections of the last 3 s: the learner withdraws them and sets the policy back to
its weights from before them; the record marks them (`undo` and `withdrawn` events) and deletes nothing.

**`WS /ws/frames?token=KEY`**: the live frames the page draws (server -> browser only; what the client
sends is ignored). Each message is binary, one step's frames: a 4-byte big-endian header length, the header
(JSON `{{"step": N, "parts": [{{"slot": "scene"|"input"|"predicted", "format": "jpeg"|"gray", "width": W,
"height": H, "bytes": B}}, ...], "status": "episode 3, step 120 · ..."}}`; `status`, the line of counters the page
shows under the frames, may be absent), then each part's bytes in that order (`gray`: W x H raw 8-bit pixels). Only
the newest step's frames are sent, so a slow tab skips frames. A server without the browser UI closes it (1003).
"""
