// dvstear wire-chaser collision sensor (Arduino Uno/Nano/Leonardo).
//
// Wiring: the wire goes to pin 2 (INPUT_PULLUP), the ring (through the instrument or a thin lead)
// to GND. Touching the wire with the ring closes the circuit and pulls pin 2 LOW.
//
// Protocol (read by dvstear.recording.collision_sensor; emulated by dvstear.sim.collision):
//   115200 baud; after reset one banner line "# dvstear wire-chaser v1", then every 10 ms one line
//   "<millis>,<contact>\r\n" with millis() since reset and contact 1 while touching, else 0.
//   Contact is debounced over 2 ms so a bouncing touch is reported once.

const int SENSE_PIN = 2;
const int LED_PIN = LED_BUILTIN;
const unsigned long PERIOD_MS = 10;

unsigned long next_report = 0;
bool contact = false;
unsigned long low_since = 0;

void setup() {
  pinMode(SENSE_PIN, INPUT_PULLUP);
  pinMode(LED_PIN, OUTPUT);
  Serial.begin(115200);
  while (!Serial) { }  // boards with native USB: wait for the port
  Serial.print("# dvstear wire-chaser v1\r\n");
  next_report = millis();
}

void loop() {
  unsigned long now = millis();
  bool low = digitalRead(SENSE_PIN) == LOW;
  if (low) {
    if (low_since == 0) low_since = now == 0 ? 1 : now;
    if (now - low_since >= 2) contact = true;
  } else {
    low_since = 0;
    contact = false;
  }
  digitalWrite(LED_PIN, contact ? HIGH : LOW);
  if ((long)(now - next_report) >= 0) {
    next_report += PERIOD_MS;
    Serial.print(now);
    Serial.print(contact ? ",1\r\n" : ",0\r\n");
  }
}
