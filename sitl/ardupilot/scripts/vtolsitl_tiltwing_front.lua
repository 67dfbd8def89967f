--[[
vtol-sitl tilt-wing (vehicle_models/tiltwing.toml): the front (canard) rotors in fixed-wing flight.

ArduPlane stops the VTOL motors that are not in Q_TILT_MASK once a forward transition is complete
(tiltrotor.cpp, Tiltrotor::continuous_update; assisted flight aside). This vehicle has no level
fixed-wing trim without them: its wing reaches its maximum lift first. Put into the tilt mask
instead, ArduPilot would scale their thrust by 1/cos(tilt) in the transition as if they tilted,
and they do not.

So in fixed-wing flight that is not assisted this script drives them about the 26 m/s level trim
(wing rotors WING0, front rotors FRONT0, elevator +0.36), from the pitch moments there (per unit of
output: front rotors +57 rad/s^2, wing rotors -15, elevator +11; python -m sitl.ardupilot.derive,
which also finds the level trims with this law from 22 to 30 m/s, elevator +0.25..+0.40):
  front = FRONT0 + SLOPE (wing - WING0) + MIX elevator - KQ q - KA max(0, alpha - ALPHA0_DEG)
SLOPE cancels the wing rotors' nose-down moment as TECS moves their throttle; MIX (ArduPilot's
elevator output -1..1 about its trim, positive pitches up) adds half as much again to the elevator's
pitch moment; KQ damps the pitch rate q (rad/s, the AHRS's).

The last term holds the nose down at angles of attack (alpha, from the AHRS's velocity and wind)
above ALPHA0_DEG. With the wing fully forward the pitch acceleration is flat up to about 2 deg and
rises by 2.4 rad/s^2 per deg above it (the wing, at 12 deg to the body, stalls before the canard;
derive's pitch-stiffness rows), about 12 rad/s of divergence, beyond ArduPilot's elevator loop. The
hand-over comes at 5 deg (the wing tilted up further in the transition), and a climb or a turn right
after it pitched the nose up 25-35 deg, ArduPilot's angle assist took over and began the transition
again: 5-13 times per flight of the plan. KA takes 1.7 of the 2.4 rad/s^2 per deg; the elevator the
rest. Flown (the plan, 4 flights each): KA 0.02-0.04 with KQ 0.20, and KQ 0.12-0.30 with KA 0.03,
one transition per flight and no assist; KA 0 (with KQ 0.12): 7-13 assists; KA 0.05 (KQ 0.12) and
KQ 0.05 (KA 0.03): pitch cycles of +-50 deg with the rotors' 0.1 s lag, and three flights of four
met the ground.

The script takes them once the flight has been fixed-wing and not assisted for ENTRY_MS. It runs
in its own thread, and in 14 of 131 flights before this it saw "not assisted" for one tick in the
middle of ArduPilot's transition; once it then held them for half a second and the transition took
19.6 s instead of 14 (measured). The output moves at most SLEW_PER_S. At 3.3/s the rate limit
itself made the loop cycle when the hand-over began far from trim: in a 5 m/s head wind the
transition ends at -8 deg of angle of attack and the nose swung +-60 deg down to 0.2 m above the
ground; at 10/s the plan flew in 5 m/s from four sides and 8 m/s from the north (measured).

In every VTOL mode and in assisted flight ArduPilot's own VTOL controller drives them. It starts
them from idle, and so the script hands them back: it holds them (and follows the wing rotors'
output, ArduPilot's VTOL throttle, up at HANDBACK_PER_S) until that is within HANDBACK_CLOSE of
them, or for HANDBACK_MAX_MS. Cut at once from 0.5, the nose dropped 24 deg; slewed down towards
ArduPilot's idle, 28 deg at the back transition, with 0.3-5.6 m lost there; held, 0.00-1.05 m in
RTL's back transition and 1.8-2.6 m in the plan's (20 flights). Its override then lapses after
TIMEOUT_MS.
--]]
local FRONT_SERVOS = {1, 3}   -- SERVO1, SERVO3: quad-X motors 1 and 3 (SERVOn_FUNCTION 33, 35)
local K_MOTOR1 = 33           -- SRV_Channel::k_motor1: the hand-over starts from its output
local K_WING = {34, 36}       -- k_motor2, k_motor4: the wing rotors
local K_ELEVATOR = 19         -- SRV_Channel::k_elevator, scaled -4500..4500
local FRONT0 = 0.485          -- front rotors' output at the 26 m/s level trim
local WING0 = 0.607           -- wing rotors' output there
local SLOPE = 0.27            -- 15 / 57: the wing rotors' pitch moment over the front rotors'
local MIX = 0.10              -- per unit of elevator: 6 rad/s^2 beside the elevator's 11
local KQ = 0.20               -- per rad/s of pitch rate: 11 rad/s^2 per rad/s of damping
local ALPHA0_DEG = 2.0        -- deg: above it, fully forward, the wing stalls first and the nose-up moment rises
local KA = 0.03               -- per deg above ALPHA0_DEG: 1.7 rad/s^2 per deg against the wing's 2.4
local MIN_SPEED = 5           -- m/s: below it the angle of attack is not used
local HANDBACK_PER_S = 1.0    -- output per second: up towards ArduPilot's VTOL output when it takes them back
local HANDBACK_CLOSE = 0.05   -- output: hand back once this close to it
local HANDBACK_MAX_MS = 1000  -- ms: hand back at the latest after this
local SLEW_PER_S = 10         -- output per second: 0.08 to 0.5 in 0.04 s (the rotors' own lag is 0.1 s)
local PERIOD_MS = 10
local ENTRY_MS = 30           -- ms: take them only once the flight has been fixed-wing this long
local TIMEOUT_MS = 50

local pwm_min = param:get("Q_M_PWM_MIN")
local pwm_max = param:get("Q_M_PWM_MAX")
local level = nil             -- the output now held, 0..1; nil: ArduPilot's own
local handback_ms = nil       -- ms since ArduPilot's VTOL controller asked for them back
local fixed_wing_ms = 0       -- ms for which the flight has been fixed-wing, not assisted

-- the body angle of attack from the AHRS's velocity and wind, deg; 0 without them
local function alpha_deg()
  local vel = ahrs:get_velocity_NED()
  local wind = ahrs:wind_estimate()
  if not vel or not wind then
    return 0
  end
  local air = Vector3f()
  air:x(vel:x() - wind:x())
  air:y(vel:y() - wind:y())
  air:z(vel:z() - wind:z())
  local b = ahrs:earth_to_body(air)
  if b:x() < MIN_SPEED then
    return 0
  end
  return math.deg(math.atan(b:z(), b:x()))
end

local function output(k)
  local pwm = SRV_Channels:get_output_pwm(k) or pwm_min
  return math.max(0, (pwm - pwm_min) / (pwm_max - pwm_min))
end

local function hold(x)
  local pwm = math.floor(pwm_min + x * (pwm_max - pwm_min) + 0.5)
  for _, servo in ipairs(FRONT_SERVOS) do
    SRV_Channels:set_output_pwm_chan_timeout(servo - 1, pwm, TIMEOUT_MS)
  end
end

local function slew(target, per_s)
  local step = per_s * PERIOD_MS * 0.001
  level = math.max(level - step, math.min(level + step, target))
end

local function update()
  local armed = arming:is_armed()
  local fixed_wing = armed and not quadplane:in_vtol_mode() and not quadplane:in_assisted_flight()
  fixed_wing_ms = fixed_wing and fixed_wing_ms + PERIOD_MS or 0
  local wing = 0.5 * (output(K_WING[1]) + output(K_WING[2]))   -- the wing rotors: ArduPilot's throttle
  if fixed_wing and (level ~= nil or fixed_wing_ms >= ENTRY_MS) then
    if level == nil then
      level = output(K_MOTOR1)
      gcs:send_text(6, string.format("front rotors: fixed-wing, from %.2f", level))
    end
    handback_ms = nil
    local e = math.max(-1, math.min(1, SRV_Channels:get_output_scaled(K_ELEVATOR) / 4500))
    local q = ahrs:get_gyro():y()
    slew(math.max(0, math.min(1, FRONT0 + SLOPE * (wing - WING0) + MIX * e - KQ * q
                                 - KA * math.max(0, alpha_deg() - ALPHA0_DEG))), SLEW_PER_S)
    hold(level)
  elseif level ~= nil then
    -- ArduPilot's VTOL controller starts from idle: hold until its own (the wing rotors') comes up
    handback_ms = (handback_ms or 0) + PERIOD_MS
    slew(math.max(level, wing), HANDBACK_PER_S)
    if not armed or math.abs(level - wing) < HANDBACK_CLOSE or handback_ms >= HANDBACK_MAX_MS then
      level = nil
      gcs:send_text(6, string.format("front rotors: VTOL controller after %d ms", handback_ms))
    else
      hold(level)
    end
  end
  return update, PERIOD_MS
end

gcs:send_text(6, "vtolsitl_tiltwing_front.lua running")
return update()
